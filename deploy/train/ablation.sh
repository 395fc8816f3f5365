#!/usr/bin/env bash
# Temporal-alignment ablation: none / mln / ode x seeds, each variant from the same
# checkpoint with its temporal module drawn anew (--reinit temporal, for ode too), the
# same short budget (the configs' steps), then `lasp eval` at Orin-like intervals (bf16
# inference, the same for all). Runs that already have their model / eval are skipped.
#   bash deploy/train/ablation.sh PREFIX INIT DATA [SEEDS...]      (1 thread each)
#   e.g. bash deploy/train/ablation.sh ablation6 deploy/models/lasp_small.pt data/train_s12
# configs: deploy/train/PREFIX_{none,mln,ode}.json; runs: runs/PREFIX_<t>_s<seed>
set -euo pipefail
cd "$(dirname "$0")/../.."
prefix=$1 init=$2 data=$3
shift 3
seeds=${*:-0 1 2}
for seed in $seeds; do
  for t in none mln ode; do
    out=runs/${prefix}_${t}_s${seed}
    if [ ! -f "$out/model.pt" ]; then
      python - "$prefix" "$t" "$seed" <<'PY'
import json, sys
from lasp.shared.training.config import read_document  # its `extends` chain resolved
prefix, t, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
c = read_document(f"deploy/train/{prefix}_{t}.json")
c["seed"] = seed
json.dump(c, open(f"/tmp/{prefix}_{t}_s{seed}.json", "w"))
PY
      lasp train --data "$data" --config "/tmp/${prefix}_${t}_s${seed}.json" --out "$out" \
          --init "$init" --reinit temporal --no-progress
    fi
    [ -f "$out/eval_s101.json" ] || lasp eval --data data/eval_s101 --split all \
        --checkpoint "$out/model.pt" --interval-ms orin --precision bf16 --threads 1 \
        --json "$out/eval_s101.json" --table > "$out/eval_s101.txt"
  done
done
