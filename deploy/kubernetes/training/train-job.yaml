# Rendered by `python -m lasp.engines.kube_train` (lasp/engines/kube_train.py): edit that, not this file.
apiVersion: v1
kind: Service
metadata:
  name: lasp-train
  namespace: lasp
  labels:
    app.kubernetes.io/name: lasp-train
    app.kubernetes.io/part-of: lasp-stream
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: lasp-train
  ports:
  - name: rendezvous
    port: 29400
    targetPort: 29400
---
apiVersion: batch/v1
kind: Job
metadata:
  name: lasp-train
  namespace: lasp
  labels: &id001
    app.kubernetes.io/name: lasp-train
    app.kubernetes.io/part-of: lasp-stream
spec:
  completionMode: Indexed
  completions: 2
  parallelism: 2
  backoffLimit: 0
  template:
    metadata:
      labels: *id001
    spec:
      subdomain: lasp-train
      restartPolicy: Never
      containers:
      - name: train
        image: lasp-stream:latest
        imagePullPolicy: IfNotPresent
        command:
        - sh
        - -c
        - torchrun --nnodes=2 --nproc-per-node=8 --node-rank=${JOB_COMPLETION_INDEX}
          --rdzv-backend=c10d --rdzv-endpoint=lasp-train-0.lasp-train:29400 --rdzv-id=lasp-train
          --no-python lasp train --config deploy/train/paper_r50.yaml --data /data
          --out /runs/lasp-train --no-progress --backbone-weights /data/resnet50-imagenet.pth
        ports:
        - name: rendezvous
          containerPort: 29400
        env:
        - name: OMP_NUM_THREADS
          value: '4'
        resources:
          requests:
            cpu: '32'
            memory: 256Gi
            nvidia.com/gpu: '8'
          limits:
            memory: 256Gi
            nvidia.com/gpu: '8'
        volumeMounts:
        - name: data
          mountPath: /data
          readOnly: true
        - name: runs
          mountPath: /runs
        - name: shm
          mountPath: /dev/shm
      volumes:
      - name: data
        persistentVolumeClaim:
          claimName: nuscenes
          readOnly: true
      - name: runs
        persistentVolumeClaim:
          claimName: lasp-train-runs
      - name: shm
        emptyDir:
          medium: Memory
          sizeLimit: 16Gi
