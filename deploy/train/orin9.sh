#!/usr/bin/env bash
# The short Orin-interval runs beside stage 9 (docs/training_log.md, stage 9): the temporal
# ablation (none / mln / ode, each from the shipped checkpoint with its temporal module drawn
# anew, 300 steps of the stage-9 recipe) and the forecasting baseline (labels at t + 556 ms,
# 300 steps), one after the other, 1 thread each. Runs that have their model.pt are skipped.
#   bash deploy/train/orin9.sh DATA [INIT]     e.g. bash deploy/train/orin9.sh data/train_s12
set -euo pipefail
cd "$(dirname "$0")/../.."
data=$1
init=${2:-deploy/models/lasp_small.pt}
for t in mln none ode; do
  out=runs/ablation9_${t}
  [ -f "$out/model.pt" ] || lasp train --data "$data" --config "deploy/train/ablation9_${t}.json" \
      --out "$out" --init "$init" --reinit temporal --no-progress
done
out=runs/forecast9
[ -f "$out/model.pt" ] || lasp train --data "$data" --config deploy/train/forecast9.json \
    --out "$out" --init "$init" --no-progress
