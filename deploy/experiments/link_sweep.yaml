# The detector worker on its own test host (a network namespace joined by a veth pair; root
# only), the link between it and the rest unconstrained, then rate-limited with tc tbf: a
# 6-camera frame takes longer to reach the worker, which shows as frame transport delay and
# as detection age. A netem delay (`delay_ms`) needs the kernel's sch_netem; where it is
# missing the grid is refused before anything runs.
#   sudo lasp experiment --grid deploy/experiments/link_sweep.yaml
name: link_sweep
cpus: [1.0]
profiles: [gtx1060]
net:
  - local
  - {name: veth}
  - {name: 8mbit, rate_mbit: 8}
  - {name: 4mbit, rate_mbit: 4}
methods: [zero-hold, constant-velocity, kalman-held, kalman]
plot_latency: end_to_end  # the detector latency is the same at every point: the link is what varies
env:
  LASP_SPLIT: val
  LASP_DETECTOR: replay  # the noisy-GT stand-in: the link is what varies
timeout_s: 300
