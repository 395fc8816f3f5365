# The paper's Table II on the shipped synthetic world: for each platform, the baseline
# (MLN alignment, its output held: zero-hold) at the baseline's rate, and LASP (ODE +
# trajectory compensation) at LASP's rate; the rates are the paper's (deploy/profiles).
# The RTX 3090 and GTX 1060 are faster than one CPU here: those points play under time
# dilation (dilation: auto), so their latency in data time is the platform's.
#   lasp experiment deploy/experiments/paper_table2.yaml
name: paper_table2
description: >
  Table II of the LASP paper: online detection on three platforms, the MLN baseline at
  StreamPETR's rate with zero-hold, LASP at its own rate with its trajectories.
net: [local]
methods: [zero-hold, kalman-held, kalman, trajectory]
dilation: auto
env:
  LASP_SPLIT: val
timeout_s: 900
points:
  - {name: rtx3090-baseline, profile: rtx3090_streampetr, optional: true,
     env: {LASP_CHECKPOINT: deploy/models/lasp_mln_orin.pt}}
  - {name: rtx3090-lasp, profile: rtx3090}
  - {name: gtx1060-baseline, profile: gtx1060_streampetr, optional: true,
     env: {LASP_CHECKPOINT: deploy/models/lasp_mln_orin.pt}}
  - {name: gtx1060-lasp, profile: gtx1060}
  - {name: orin-baseline, profile: orin_streampetr, optional: true,
     env: {LASP_CHECKPOINT: deploy/models/lasp_mln_orin.pt}}
  - {name: orin-lasp, profile: orin}
paper:
  title: "Table II: online, per platform (ours on the synthetic world; the paper's nuScenes figure in brackets)"
  columns: [fps, mAP, NDS, mATE, offline_mAP, ratio]
  figure: bars
  rows:
    - {label: "RTX 3090, baseline (MLN, zero-hold)", point: rtx3090-baseline, method: zero-hold,
       paper: {fps: 26.1, mAP: 0.391, NDS: 0.493, mATE: 0.687}}
    - {label: "RTX 3090, LASP (ODE, trajectories)", point: rtx3090-lasp, method: trajectory,
       paper: {fps: 24.3, mAP: 0.403, NDS: 0.506, mATE: 0.667}}
    - {label: "GTX 1060, baseline (MLN, zero-hold)", point: gtx1060-baseline, method: zero-hold,
       paper: {fps: 6.4, mAP: 0.368, NDS: 0.489, mATE: 0.693}}
    - {label: "GTX 1060, LASP (ODE, trajectories)", point: gtx1060-lasp, method: trajectory,
       paper: {fps: 5.9, mAP: 0.398, NDS: 0.511, mATE: 0.655}}
    - {label: "Orin, baseline (MLN, zero-hold)", point: orin-baseline, method: zero-hold,
       paper: {fps: 2.1, mAP: 0.299, NDS: 0.455, mATE: 0.712}}
    - {label: "Orin, LASP (ODE, trajectories)", point: orin-lasp, method: trajectory,
       paper: {fps: 1.8, mAP: 0.353, NDS: 0.490, mATE: 0.671}}
    - {label: "Orin, LASP detections, zero-hold", point: orin-lasp, method: zero-hold}
    - {label: "Orin, LASP detections, Kalman held (not moved to the query time)",
       point: orin-lasp, method: kalman-held}
    - {label: "Orin, LASP detections, Kalman (ours)", point: orin-lasp, method: kalman}
    - {label: "Orin, headroom oracle (ground truth; analysis only)", point: orin-lasp,
       method: oracle}
  reading: >
    The paper's FPS is the detector's own rate on the platform; ours is the rate the
    worker achieved in data time (a dilated point plays slower and pads in wall time).
    The baseline rows use the MLN checkpoint trained at Orin intervals
    (deploy/models/lasp_mln_orin.pt, deploy/train/orin9.sh). On this data the rate is
    capped at 12 FPS, the sweep rate: a detector cannot answer faster than frames come.
