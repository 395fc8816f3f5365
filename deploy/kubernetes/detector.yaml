# Generated from docker-compose.yml by `lasp kube render` (lasp/engines/kube.py): edit that file, not this one.
apiVersion: batch/v1
kind: Job
metadata:
  name: detector
  namespace: lasp
  labels:
    app.kubernetes.io/name: detector
    app.kubernetes.io/part-of: lasp-stream
spec:
  backoffLimit: 6
  template:
    metadata:
      labels:
        app.kubernetes.io/name: detector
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
      nodeSelector:
        lasp.role: edge
      initContainers:
      - name: wait-for-router
        image: lasp-stream:latest
        imagePullPolicy: IfNotPresent
        command:
        - python
        - -c
        - |
          import os, socket, sys, time
          while True:
              try:
                  socket.create_connection((sys.argv[1], int(sys.argv[2])), 2).close()
                  break
              except OSError:
                  time.sleep(0.5)
          os.execvp(sys.argv[3], sys.argv[3:])
        - router
        - '7447'
        - 'true'
      containers:
      - name: detector
        image: lasp-stream:latest
        imagePullPolicy: IfNotPresent
        args:
        - lasp
        - serve
        - detector
        - --name
        - detector-0
        - --detector
        - lasp
        - --checkpoint
        - /models/lasp_small.pt
        - --precision
        - fp32
        - --results
        - /runs/inputs/noisy_gt.json
        - --profile
        - /etc/lasp/profiles/orin.json
        - --rate
        - '1.0'
        - --seed
        - '0'
        - --metrics-port
        - '9102'
        env:
        - name: LASP_RUN
          value: bench
        - name: LASP_DATA
          value: /data
        - name: LASP_ZENOH_MODE
          value: client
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
        - name: LASP_CPUS
          value: '1.0'
        - name: LASP_SIM_LATENCY
          value: profile
        - name: LASP_SIM_FACTOR
          value: '1'
        - name: LASP_ZENOH_USER
          value: lasp
        - name: LASP_ZENOH_PASSWORD_FILE
          value: /run/secrets/zenoh_password
        ports:
        - name: metrics
          containerPort: 9102
          protocol: TCP
        resources:
          limits:
            cpu: '1'
          requests:
            cpu: '1'
        volumeMounts:
        - name: data
          mountPath: /data
          readOnly: true
        - name: runs
          mountPath: /runs
        - name: models
          mountPath: /models
          readOnly: true
        - name: zenoh-auth
          mountPath: /run/secrets
          readOnly: true
        - name: latency-profile
          mountPath: /etc/lasp/profiles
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
      - name: models
        hostPath:
          path: /srv/lasp/deploy/models
          type: Directory
      - name: zenoh-auth
        secret:
          secretName: zenoh-auth
          defaultMode: 288
          items:
          - key: zenoh_password
            path: zenoh_password
      - name: latency-profile
        configMap:
          name: latency-profile
      restartPolicy: OnFailure
---
apiVersion: v1
kind: Service
metadata:
  name: detector
  namespace: lasp
  labels:
    app.kubernetes.io/name: detector
    app.kubernetes.io/part-of: lasp-stream
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: detector
  ports:
  - name: metrics
    port: 9102
    targetPort: metrics
    protocol: TCP
