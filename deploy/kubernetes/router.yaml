# Generated from docker-compose.yml by `lasp kube render` (lasp/engines/kube.py): edit that file, not this one.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: router
  namespace: lasp
  labels:
    app.kubernetes.io/name: router
    app.kubernetes.io/part-of: lasp-stream
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: router
  template:
    metadata:
      labels:
        app.kubernetes.io/name: router
        app.kubernetes.io/part-of: lasp-stream
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      shareProcessNamespace: true
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
      affinity:
        nodeAffinity:
          requiredDuringSchedulingIgnoredDuringExecution:
            nodeSelectorTerms:
            - matchExpressions:
              - key: node-role.kubernetes.io/control-plane
                operator: Exists
      tolerations:
      - key: node-role.kubernetes.io/control-plane
        operator: Exists
        effect: NoSchedule
      containers:
      - name: router
        image: lasp-stream:latest
        imagePullPolicy: IfNotPresent
        args:
        - lasp
        - serve
        - router
        - --listen
        - tcp/0.0.0.0:7447
        - --metrics-port
        - '9100'
        env:
        - name: LASP_RUN
          value: bench
        - name: LASP_DATA
          value: /data
        - name: LASP_ZENOH_MODE
          value: router
        - name: LASP_ZENOH_CONNECT
          value: tcp/router:7447
        - name: LASP_ZENOH_MULTICAST
          value: 'false'
        - name: LASP_ZENOH_LEASE_MS
          value: '1000'
        - name: LASP_ZENOH_SHM
          value: 'false'
        - name: LASP_CLOCK
          value: wall
        - name: LASP_SIM_TIMEOUT
          value: '60'
        - name: LASP_ZENOH_USER
          value: lasp
        - name: LASP_ZENOH_PASSWORD_FILE
          value: /run/secrets/zenoh_password
        - name: LASP_ZENOH_AUTH_FILE
          value: /run/secrets/zenoh_users
        ports:
        - name: zenoh
          containerPort: 7447
          protocol: TCP
        - name: metrics
          containerPort: 9100
          protocol: TCP
        readinessProbe:
          tcpSocket:
            port: 7447
          periodSeconds: 2
        volumeMounts:
        - name: data
          mountPath: /data
          readOnly: true
        - name: runs
          mountPath: /runs
        - name: zenoh-auth
          mountPath: /run/secrets
          readOnly: true
      volumes:
      - name: data
        hostPath:
          path: /srv/lasp/data/synth
          type: Directory
      - name: runs
        hostPath:
          path: /srv/lasp/runs
          type: DirectoryOrCreate
      - name: zenoh-auth
        secret:
          secretName: zenoh-auth
          defaultMode: 288
          items:
          - key: zenoh_password
            path: zenoh_password
          - key: zenoh_users
            path: zenoh_users
      restartPolicy: Always
---
apiVersion: v1
kind: Service
metadata:
  name: router
  namespace: lasp
  labels:
    app.kubernetes.io/name: router
    app.kubernetes.io/part-of: lasp-stream
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: router
  ports:
  - name: zenoh
    port: 7447
    targetPort: zenoh
    protocol: TCP
  - name: metrics
    port: 9100
    targetPort: metrics
    protocol: TCP
