# The paper's Figure 2: online mAP against the streaming rate for one model (the shipped
# checkpoint), 12 / 6 / 4 / 3 / 2 / 1.5 / 1 Hz, i.e. a detector latency of 1000 / rate ms
# (`fps:N` profiles, lognormal sigma 0.1), one line per compensator and the offline line.
# Rates faster than this host's compute play under time dilation (dilation: auto).
#   lasp experiment deploy/experiments/paper_fig2.yaml
#   lasp experiment deploy/experiments/paper_fig2.yaml --detector replay   # the noisy-GT stand-in
name: paper_fig2
description: >
  Figure 2 of the LASP paper: one model at seven streaming rates; the gain of
  compensation over zero-hold should grow with latency.
net: [local]
methods: [zero-hold, constant-velocity, kalman-held, kalman, trajectory]
dilation: auto
env:
  LASP_SPLIT: val
timeout_s: 900
points:
  - {name: 12hz, profile: "fps:12"}
  - {name: 6hz, profile: "fps:6"}
  - {name: 4hz, profile: "fps:4"}
  - {name: 3hz, profile: "fps:3"}
  - {name: 2hz, profile: "fps:2"}
  - {name: 1.5hz, profile: "fps:1.5"}
  - {name: 1hz, profile: "fps:1"}
paper:
  title: "Figure 2: online mAP against the streaming rate (one model)"
  figure: rate
  reading: >
    The paper's Fig. 2 (nuScenes, its model): online mAP falls as the rate falls, sharply
    below 2 Hz, and the gain of LASP's compensation over the baseline grows with latency.
