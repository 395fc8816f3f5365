#!/usr/bin/env bash
# Temporal-alignment ablation of the stage-4 recipe: none / mln / ode x seeds 0 1 2, each from
# the stage-4a checkpoint (stage 4 stopped at step 900) with its temporal module drawn
# anew, 150 steps, then `lasp eval` at Orin-like intervals (bf16 inference, the same for all).
#   bash deploy/train/ablation4.sh [SEEDS...]      (default: 0 1 2; 1 thread each)
set -euo pipefail
cd "$(dirname "$0")/../.."
seeds=${*:-0 1 2}
for seed in $seeds; do
  for t in none mln ode; do
    out=runs/ablation4_${t}_s${seed}
    if [ ! -f "$out/model.pt" ]; then
      python - "$t" "$seed" <<'PY'
import json, sys
t, seed = sys.argv[1], int(sys.argv[2])
c = json.load(open(f"deploy/train/ablation4_{t}.json"))
c["seed"] = seed
json.dump(c, open(f"/tmp/ablation4_{t}_s{seed}.json", "w"))
PY
      lasp train --data data/train_s11 --config /tmp/ablation4_${t}_s${seed}.json --out "$out" \
          --init runs/lasp_stage4a/checkpoint_last.pt --reinit temporal --no-progress
    fi
    [ -f "$out/eval_s101.json" ] || lasp eval --data data/eval_s101 --split all \
        --checkpoint "$out/model.pt" --interval-ms orin --precision bf16 --threads 1 \
        --json "$out/eval_s101.json" --table > "$out/eval_s101.txt"
  done
done
