# The paper's Table III: temporal alignment none / MLN / ODE, online on Orin (556 ms), each
# with trajectory compensation. The three checkpoints are the Orin-interval ablation of
# deploy/train/orin9.sh (same init, same budget, temporal module drawn anew for all three);
# the shipped model is a fourth row for reference.
#   lasp experiment deploy/experiments/paper_table3.yaml
name: paper_table3
description: >
  Table III of the LASP paper: the temporal alignment of the propagated queries (none,
  MLN, ODE) online on Orin, trajectory compensation on every row.
net: [local]
methods: [zero-hold, trajectory]
dilation: auto
env:
  LASP_SPLIT: val
timeout_s: 900
points:
  - {name: none, profile: orin, optional: true, env: {LASP_CHECKPOINT: deploy/models/lasp_none_orin.pt}}
  - {name: mln, profile: orin, optional: true, env: {LASP_CHECKPOINT: deploy/models/lasp_mln_orin.pt}}
  - {name: ode, profile: orin, optional: true, env: {LASP_CHECKPOINT: deploy/models/lasp_ode_orin.pt}}
  - {name: shipped, profile: orin}
paper:
  title: "Table III: temporal alignment, online on Orin (ours; the paper's in brackets)"
  columns: [mAP, mATE, mASE, mAOE, mAAE]
  figure: bars
  rows:
    - {label: "no alignment", point: none, method: trajectory, paper: {mAP: 0.327, mATE: 0.713}}
    - {label: "MLN", point: mln, method: trajectory, paper: {mAP: 0.343, mATE: 0.704}}
    - {label: "ODE (LASP)", point: ode, method: trajectory, paper: {mAP: 0.353, mATE: 0.671}}
    - {label: "shipped model (ODE, the shipped stage)", point: shipped, method: trajectory}
  reading: >
    One seed per variant (300 steps each from the stage-8 checkpoint at Orin intervals);
    the run-to-run spread of a ./dev bench run is about 0.007 mAP, so differences smaller
    than that are not resolved here.
