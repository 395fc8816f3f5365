# Generated from docker-compose.yml by `lasp kube render` (lasp/engines/kube.py): edit that file, not this one.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: prometheus
  namespace: lasp
  labels:
    app.kubernetes.io/name: prometheus
    app.kubernetes.io/part-of: lasp-stream
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: prometheus
  template:
    metadata:
      labels:
        app.kubernetes.io/name: prometheus
        app.kubernetes.io/part-of: lasp-stream
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      shareProcessNamespace: true
      securityContext:
        fsGroup: 65534
        fsGroupChangePolicy: OnRootMismatch
      containers:
      - name: prometheus
        image: prom/prometheus:v2.53.0
        imagePullPolicy: IfNotPresent
        command:
        - /bin/sh
        - -c
        args:
        - sed "s/__LASP_RUN__/$${LASP_RUN}/g" /etc/prometheus/prometheus.yml > /prometheus/prometheus.run.yml
          && exec /bin/prometheus --config.file=/prometheus/prometheus.run.yml --storage.tsdb.path=/prometheus
          --storage.tsdb.retention.time=15d --web.listen-address=:9090
        env:
        - name: LASP_RUN
          value: bench
        ports:
        - name: tcp-9090
          containerPort: 9090
          protocol: TCP
        volumeMounts:
        - name: etc-prometheus-prometheus-yml
          mountPath: /etc/prometheus/prometheus.yml
          readOnly: true
        - name: prometheus-data
          mountPath: /prometheus
      volumes:
      - name: etc-prometheus-prometheus-yml
        hostPath:
          path: /srv/lasp/deploy/prometheus/prometheus.yml
          type: File
      - name: prometheus-data
        persistentVolumeClaim:
          claimName: prometheus-data
      restartPolicy: Always
---
apiVersion: v1
kind: Service
metadata:
  name: prometheus
  namespace: lasp
  labels:
    app.kubernetes.io/name: prometheus
    app.kubernetes.io/part-of: lasp-stream
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: prometheus
  ports:
  - name: tcp-9090
    port: 9090
    targetPort: tcp-9090
    protocol: TCP
