# Redis Cluster for the scenepolicy sessions: 6 Redis nodes (3 primaries, 3 replicas), each with its
# append-only file (appendfsync everysec) on its own volume; the service talks to it with
# SCENEPOLICY_STORE=rediscluster://... (service/store/cluster_store.py says what differs from one
# Redis). Nodes announce their pod host names, so a pod that restarts on another IP keeps its place.
# Apply with `kubectl apply -k deploy/kubernetes/cluster/` (instead of deploy/kubernetes/redis.yaml);
# the Job joins the nodes once. A managed Redis Cluster works instead: drop this file and point
# SCENEPOLICY_STORE in kustomization.yaml at it. Grow it by adding primaries in pairs (replicas 8,
# 10...) and `redis-cli --cluster add-node` / `rebalance`: docs/DEPLOY.md's capacity plan says how many.
apiVersion: v1
kind: Service
metadata:
  name: scenepolicy-redis-cluster
  namespace: scenepolicy
  labels: {app.kubernetes.io/name: scenepolicy-redis-cluster, app.kubernetes.io/part-of: scenepolicy}
spec:
  clusterIP: None
  publishNotReadyAddresses: true  # the nodes find each other before the cluster is formed
  selector: {app.kubernetes.io/name: scenepolicy-redis-cluster}
  ports:
    - {name: redis, port: 6379, targetPort: redis}
    - {name: bus, port: 16379, targetPort: bus}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: scenepolicy-redis-cluster
  namespace: scenepolicy
  labels: {app.kubernetes.io/name: scenepolicy-redis-cluster, app.kubernetes.io/part-of: scenepolicy}
spec:
  serviceName: scenepolicy-redis-cluster
  replicas: 6
  podManagementPolicy: Parallel
  selector:
    matchLabels: {app.kubernetes.io/name: scenepolicy-redis-cluster}
  template:
    metadata:
      labels: {app.kubernetes.io/name: scenepolicy-redis-cluster, app.kubernetes.io/part-of: scenepolicy}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 100
        runAsGroup: 101
        fsGroup: 101
      terminationGracePeriodSeconds: 30
      affinity:  # a primary and its replica on different machines where the cluster has them
        podAntiAffinity:
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                topologyKey: kubernetes.io/hostname
                labelSelector:
                  matchLabels: {app.kubernetes.io/name: scenepolicy-redis-cluster}
      containers:
        - name: redis
          image: scenepolicy-fleet-redis:local
          imagePullPolicy: IfNotPresent
          command: ["sh", "-c"]
          args:
            - exec redis-server --dir /data --bind 0.0.0.0 --protected-mode no
              --cluster-enabled yes --cluster-config-file /data/nodes.conf --cluster-node-timeout 5000
              --cluster-announce-hostname "$(POD_NAME).scenepolicy-redis-cluster.scenepolicy.svc"
              --cluster-preferred-endpoint-type hostname
              --appendonly yes --appendfsync everysec --save ""
              --maxmemory 768mb --maxmemory-policy noeviction
          env:
            - name: POD_NAME
              valueFrom: {fieldRef: {fieldPath: metadata.name}}
          ports:
            - {name: redis, containerPort: 6379}
            - {name: bus, containerPort: 16379}
          readinessProbe:
            exec: {command: ["redis-cli", "ping"]}
            periodSeconds: 5
            timeoutSeconds: 2
          livenessProbe:
            exec: {command: ["redis-cli", "ping"]}
            initialDelaySeconds: 10
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          resources:
            requests: {cpu: 500m, memory: 512Mi}
            limits: {memory: 1Gi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: ["ALL"]}
          volumeMounts:
            - {name: data, mountPath: /data}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 4Gi}
---
# Joins the 6 nodes into 3 primaries with one replica each, once (a formed cluster is left alone).
apiVersion: batch/v1
kind: Job
metadata:
  name: scenepolicy-redis-cluster-create
  namespace: scenepolicy
  labels: {app.kubernetes.io/name: scenepolicy-redis-cluster-create, app.kubernetes.io/part-of: scenepolicy}
spec:
  backoffLimit: 10
  template:
    metadata:
      labels: {app.kubernetes.io/name: scenepolicy-redis-cluster-create, app.kubernetes.io/part-of: scenepolicy}
    spec:
      restartPolicy: OnFailure
      securityContext:
        runAsNonRoot: true
        runAsUser: 100
        runAsGroup: 101
      containers:
        - name: create
          image: scenepolicy-fleet-redis:local
          imagePullPolicy: IfNotPresent
          command: ["sh", "-c"]
          args:
            - N=scenepolicy-redis-cluster.scenepolicy.svc;
              if redis-cli -h scenepolicy-redis-cluster-0.$N cluster info | grep -q cluster_state:ok; then exit 0; fi;
              exec redis-cli --cluster create
              scenepolicy-redis-cluster-0.$N:6379 scenepolicy-redis-cluster-1.$N:6379
              scenepolicy-redis-cluster-2.$N:6379 scenepolicy-redis-cluster-3.$N:6379
              scenepolicy-redis-cluster-4.$N:6379 scenepolicy-redis-cluster-5.$N:6379
              --cluster-replicas 1 --cluster-yes
          resources:
            requests: {cpu: 50m, memory: 32Mi}
            limits: {memory: 64Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: ["ALL"]}
