# The paper's Table IV: motion compensation online on Orin (556 ms). One run of the shipped
# model gives zero-hold, velocity-based, LASP trajectories, the Kalman tracker (ours,
# beyond the paper), the same tracker held at its tracks' data time (what tracking wins
# without compensating) and the headroom oracle on the very same detections; the accelerated row
# is the same model at the TensorRT rate (3.4 FPS, 294 ms); the forecasting row is a model
# trained with labels at t + 556 ms (deploy/train/orin9.sh).
#   lasp experiment deploy/experiments/paper_table4.yaml
name: paper_table4
description: >
  Table IV of the LASP paper: compensating the latency on Orin, every compensator on one
  detector stream, plus the faster (TensorRT) platform and a forecasting model.
net: [local]
methods: [zero-hold, constant-velocity, kalman-held, kalman, trajectory]
dilation: auto
env:
  LASP_SPLIT: val
timeout_s: 900
points:
  - {name: lasp-orin, profile: orin}
  - {name: accelerated, profile: orin_trt}
  - {name: forecasting, profile: orin, optional: true,
     env: {LASP_CHECKPOINT: deploy/models/lasp_forecast_orin.pt}}
paper:
  title: "Table IV: motion compensation, online on Orin (ours; the paper's in brackets)"
  columns: [mAP, NDS, mATE, ratio]
  figure: bars
  rows:
    - {label: zero-hold, point: lasp-orin, method: zero-hold, paper: {mAP: 0.304, mATE: 0.680}}
    - {label: "forecasting (labels at t + 556 ms)", point: forecasting, method: zero-hold,
       paper: {mAP: 0.314, mATE: 0.683}}
    - {label: velocity-based, point: lasp-orin, method: constant-velocity,
       paper: {mAP: 0.331, mATE: 0.683}}
    - {label: "accelerated (3.4 FPS, TensorRT rate)", point: accelerated, method: zero-hold,
       paper: {mAP: 0.334, mATE: 0.685}}
    - {label: LASP trajectories, point: lasp-orin, method: trajectory,
       paper: {mAP: 0.353, mATE: 0.671}}
    - {label: "Kalman tracker, held (not moved to the query time)", point: lasp-orin,
       method: kalman-held}
    - {label: "Kalman tracker (ours)", point: lasp-orin, method: kalman}
    - {label: "headroom oracle (ground truth; analysis only)", point: lasp-orin, method: oracle}
  reading: >
    The oracle moves each detected box by the true motion of the ground-truth object it
    matches: the most that moving the latest detections can win back, not a method; a
    tracker, which fuses frames, can exceed it.
