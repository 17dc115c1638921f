# Redis for the scenepolicy sessions: one instance, append-only file on a persistent volume, as in
# deploy/compose.yaml. For a fleet one Redis cannot carry, cluster/ holds a 6-node Redis Cluster.
# A managed Redis (one primary with persistence, or Sentinel) works instead: skip this file and
# point SCENEPOLICY_STORE in scenepolicy.yaml at it (rediss:// for TLS).
# The image is deploy/redis's (Debian's redis-server): push it to the cluster's registry under
# this name, or use any Redis >= 6 image with the same arguments.
apiVersion: v1
kind: Service
metadata:
  name: scenepolicy-redis
  namespace: scenepolicy
  labels: {app.kubernetes.io/name: scenepolicy-redis, app.kubernetes.io/part-of: scenepolicy}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: scenepolicy-redis}
  ports:
    - {name: redis, port: 6379, targetPort: redis}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: scenepolicy-redis
  namespace: scenepolicy
  labels: {app.kubernetes.io/name: scenepolicy-redis, app.kubernetes.io/part-of: scenepolicy}
spec:
  serviceName: scenepolicy-redis
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: scenepolicy-redis}
  template:
    metadata:
      labels: {app.kubernetes.io/name: scenepolicy-redis, app.kubernetes.io/part-of: scenepolicy}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 100
        runAsGroup: 101
        fsGroup: 101
      terminationGracePeriodSeconds: 30
      containers:
        - name: redis
          image: scenepolicy-fleet-redis:local
          imagePullPolicy: IfNotPresent
          # noeviction below the container's limit: full, Redis refuses writes (503 store_unavailable)
          # instead of evicting session keys or being killed; the service refuses an evicting policy
          args: ["--dir", "/data", "--bind", "0.0.0.0", "--protected-mode", "no",
                 "--appendonly", "yes", "--appendfsync", "everysec", "--save", "",
                 "--maxmemory", "768mb", "--maxmemory-policy", "noeviction"]
          ports:
            - {name: redis, containerPort: 6379}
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
            requests: {cpu: 100m, memory: 256Mi}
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
          requests: {storage: 2Gi}
