# Generated from docker-compose.yml by `lasp kube render` (lasp/engines/kube.py): edit that file, not this one.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: grafana-data
  namespace: lasp
  labels:
    app.kubernetes.io/name: grafana-data
    app.kubernetes.io/part-of: lasp-stream
spec:
  accessModes:
  - ReadWriteOnce
  resources:
    requests:
      storage: 1Gi
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: prometheus-data
  namespace: lasp
  labels:
    app.kubernetes.io/name: prometheus-data
    app.kubernetes.io/part-of: lasp-stream
spec:
  accessModes:
  - ReadWriteOnce
  resources:
    requests:
      storage: 1Gi
