# Generated from docker-compose.yml by `lasp kube render` (lasp/engines/kube.py): edit that file, not this one.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: grafana
  namespace: lasp
  labels:
    app.kubernetes.io/name: grafana
    app.kubernetes.io/part-of: lasp-stream
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: grafana
  template:
    metadata:
      labels:
        app.kubernetes.io/name: grafana
        app.kubernetes.io/part-of: lasp-stream
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      shareProcessNamespace: true
      securityContext:
        fsGroup: 65534
        fsGroupChangePolicy: OnRootMismatch
      containers:
      - name: grafana
        image: grafana/grafana:11.1.0
        imagePullPolicy: IfNotPresent
        env:
        - name: GF_AUTH_ANONYMOUS_ENABLED
          value: 'true'
        - name: GF_AUTH_ANONYMOUS_ORG_ROLE
          value: Viewer
        - name: GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH
          value: /etc/lasp/dashboards/lasp-run.json
        ports:
        - name: tcp-3000
          containerPort: 3000
          protocol: TCP
        volumeMounts:
        - name: etc-grafana-provisioning
          mountPath: /etc/grafana/provisioning
          readOnly: true
        - name: etc-lasp-dashboards
          mountPath: /etc/lasp/dashboards
          readOnly: true
        - name: grafana-data
          mountPath: /var/lib/grafana
      volumes:
      - name: etc-grafana-provisioning
        hostPath:
          path: /srv/lasp/deploy/grafana/provisioning
          type: Directory
      - name: etc-lasp-dashboards
        hostPath:
          path: /srv/lasp/deploy/grafana/dashboards
          type: Directory
      - name: grafana-data
        persistentVolumeClaim:
          claimName: grafana-data
      restartPolicy: Always
---
apiVersion: v1
kind: Service
metadata:
  name: grafana
  namespace: lasp
  labels:
    app.kubernetes.io/name: grafana
    app.kubernetes.io/part-of: lasp-stream
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: grafana
  ports:
  - name: tcp-3000
    port: 3000
    targetPort: tcp-3000
    protocol: TCP
