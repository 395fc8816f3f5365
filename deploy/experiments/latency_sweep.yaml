# The streaming benchmark's latency sweep on the shipped synthetic world (the paper's Fig. 4
# in small): the same detections (noisy ground truth, the `replay` plugin) served at the
# latencies of three platform profiles, every compensator on each run's one detector stream.
#   lasp experiment --grid deploy/experiments/latency_sweep.yaml
# Three points of ~50 s each (two 20 s val scenes plus start-up) on the default world.
name: latency_sweep
description: >
  Detector latency from three platform profiles (RTX 3090-, GTX 1060- and Orin-like;
  deploy/profiles) at a full CPU, one host. Online mAP/NDS against detector latency and
  streaming frame rate, one line per compensator, and online/offline ratio per method.
cpus: [1.0]
profiles: [rtx3090, gtx1060, orin]
net: [local]
methods: [zero-hold, constant-velocity, kalman-held, kalman, trajectory]
env:
  LASP_SPLIT: val
  LASP_DETECTOR: replay  # the noisy-GT stand-in: the same detections at every latency
timeout_s: 300
