# Generated from docker-compose.yml by `lasp kube render` (lasp/engines/kube.py): edit that file, not this one.
apiVersion: v1
kind: Namespace
metadata:
  name: lasp
  labels:
    app.kubernetes.io/part-of: lasp-stream
