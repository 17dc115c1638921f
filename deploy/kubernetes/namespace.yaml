apiVersion: v1
kind: Namespace
metadata:
  name: scenepolicy
  labels: {app.kubernetes.io/part-of: scenepolicy}
