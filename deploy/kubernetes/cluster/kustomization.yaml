# The fleet on Redis Cluster: the namespace and the service of deploy/kubernetes/, the 6-node Redis
# Cluster of redis-cluster.yaml instead of redis.yaml, and the service's store pointed at it.
#   kubectl apply -k deploy/kubernetes/cluster/
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../namespace.yaml
  - ../scenepolicy.yaml
  - redis-cluster.yaml
patches:
  - target: {kind: Deployment, name: scenepolicy}
    patch: |-
      - op: replace
        path: /spec/template/spec/containers/0/env/0
        value:
          name: SCENEPOLICY_STORE
          value: "rediscluster://scenepolicy-redis-cluster-0.scenepolicy-redis-cluster.scenepolicy.svc:6379,scenepolicy-redis-cluster-1.scenepolicy-redis-cluster.scenepolicy.svc:6379,scenepolicy-redis-cluster-2.scenepolicy-redis-cluster.scenepolicy.svc:6379"
