# The scenepolicy service on Kubernetes: the same settings as deploy/compose.yaml, with the
# cluster's Service in place of HAProxy (no session affinity: every replica reads and writes the
# robots' sessions in Redis) and a HorizontalPodAutoscaler on CPU.
#
#   kubectl apply -f deploy/kubernetes/namespace.yaml
#   kubectl -n scenepolicy create secret generic scenepolicy-keys --from-file=keys.json=/path/to/keys.json
#   kubectl apply -f deploy/kubernetes/          # redis.yaml: or a managed Redis (see there)
#   # the bundle: copy the whole bundle folder (models/default/, every file in it) into the
#   # scenepolicy-bundle volume, or drop that volume to serve the bundle baked into the image
#
# Readiness (/readyz: bundle loaded, warm-up done, Redis reachable) decides whether a pod is an
# endpoint of the Service, so a pod that is starting or cut off from Redis gets no robot;
# liveness (/healthz) restarts a hung process; the startup probe gives a first start (a GPU
# node building TensorRT engines) up to 10 minutes before liveness counts.
#
# Resources from `make fleet-test` on the 2-core dev machine (README "Fleet"): one replica with
# 16 robots sending back to back used about 1.3 cores (docker stats median 133%, max 134%) and
# at most 141 MiB (99 MiB idle). Request one core and 256 Mi; no CPU limit (throttling only adds
# latency), a memory limit of 512 Mi, which the decode slots and the bodies' byte budget are sized
# to (docs/DEPLOY.md "Memory and descriptors"). The autoscaler adds replicas above 70% of the CPU request.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: scenepolicy
  namespace: scenepolicy
  labels: {app.kubernetes.io/name: scenepolicy, app.kubernetes.io/part-of: scenepolicy}
spec:
  replicas: 3
  revisionHistoryLimit: 5
  selector:
    matchLabels: {app.kubernetes.io/name: scenepolicy}
  strategy:
    type: RollingUpdate
    rollingUpdate: {maxUnavailable: 0, maxSurge: 1}
  template:
    metadata:
      labels: {app.kubernetes.io/name: scenepolicy, app.kubernetes.io/part-of: scenepolicy}
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile: {type: RuntimeDefault}
      terminationGracePeriodSeconds: 30
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels: {app.kubernetes.io/name: scenepolicy}
      containers:
        - name: scenepolicy
          # the image of `make image` (Dockerfile), pushed to the cluster's registry
          image: scenepolicy:latest
          imagePullPolicy: IfNotPresent
          env:
            - {name: SCENEPOLICY_STORE, value: "redis://scenepolicy-redis:6379/0"}
            - {name: SCENEPOLICY_BUNDLE, value: /models/default}
            - {name: SCENEPOLICY_KEYS_FILE, value: /run/secrets/scenepolicy/keys.json}
            - {name: SCENEPOLICY_HOST, value: 0.0.0.0}
            - {name: SCENEPOLICY_PORT, value: "8000"}
            - {name: SCENEPOLICY_THREADS, value: "1"}
            - {name: OMP_NUM_THREADS, value: "1"}
            - {name: SCENEPOLICY_LOCK_LEASE_S, value: "10"}
          ports:
            - {name: http, containerPort: 8000}
          startupProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 5
            failureThreshold: 120
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 2
            successThreshold: 1
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            # let the Service drop the endpoint before SIGTERM; uvicorn then drains in-flight requests
            preStop:
              exec: {command: ["sleep", "5"]}
          resources:
            requests: {cpu: "1", memory: 256Mi}
            limits: {memory: 512Mi}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: {drop: ["ALL"]}
          volumeMounts:
            - {name: keys, mountPath: /run/secrets/scenepolicy, readOnly: true}
            - {name: bundle, mountPath: /models/default, readOnly: true}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: keys
          secret:
            secretName: scenepolicy-keys
            defaultMode: 0440
        - name: bundle
          persistentVolumeClaim:
            claimName: scenepolicy-bundle
            readOnly: true
        - name: tmp
          emptyDir: {sizeLimit: 64Mi}
---
# The whole bundle folder, read by every replica.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: scenepolicy-bundle
  namespace: scenepolicy
  labels: {app.kubernetes.io/name: scenepolicy, app.kubernetes.io/part-of: scenepolicy}
spec:
  accessModes: ["ReadOnlyMany"]
  resources:
    requests: {storage: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: scenepolicy
  namespace: scenepolicy
  labels: {app.kubernetes.io/name: scenepolicy, app.kubernetes.io/part-of: scenepolicy}
spec:
  type: ClusterIP
  sessionAffinity: None
  selector: {app.kubernetes.io/name: scenepolicy}
  ports:
    - {name: http, port: 80, targetPort: http}
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: scenepolicy
  namespace: scenepolicy
  labels: {app.kubernetes.io/name: scenepolicy, app.kubernetes.io/part-of: scenepolicy}
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: scenepolicy}
  minReplicas: 3
  maxReplicas: 12
  metrics:
    - type: Resource
      resource:
        name: cpu
        target: {type: Utilization, averageUtilization: 70}
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
---
# Voluntary disruptions (node drains, upgrades) keep at least two replicas serving.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: scenepolicy
  namespace: scenepolicy
  labels: {app.kubernetes.io/name: scenepolicy, app.kubernetes.io/part-of: scenepolicy}
spec:
  minAvailable: 2
  selector:
    matchLabels: {app.kubernetes.io/name: scenepolicy}
