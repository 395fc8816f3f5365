#!/usr/bin/env bash
# Train LASP on a machine with one CUDA GPU, its own PyTorch and no package access.
#   deploy/train/gpu.sh OUTDIR
# Needs only python3 with torch, numpy, msgpack and opencv (no scipy, tqdm, zenoh).
# It writes a training world on the machine's cores, fine-tunes the shipped checkpoint
# at the paper's batch size (8) for at most the config's time budget (420 s), and
# leaves in OUTDIR: model.pt (float16, the file to ship), train_config.json,
# train_log.jsonl, checkpoint_last.pt, world.log and train.log. Everything fits in
# ~10 minutes of device time with the defaults; the knobs are environment variables:
#   LASP_GPU_SCENES (64)  LASP_GPU_DURATION (20 s)  LASP_GPU_CONFIG (lasp_small_gpu.json)
#   LASP_GPU_STEPS (the config's)  LASP_GPU_BATCH (the config's)  LASP_GPU_BUDGET_S (the config's)
#   LASP_GPU_INIT (deploy/models/lasp_small.pt)  LASP_GPU_PRECISION (the config's: bf16)
#   PYTHON (python3)
set -euo pipefail
[ $# -eq 1 ] || { sed -n '2,13p' "$0" >&2; exit 2; }
repo=$(cd "$(dirname "$0")/../.." && pwd)
out=$(mkdir -p "$1" && cd "$1" && pwd)
py=${PYTHON:-python3}
work=$(mktemp -d "${TMPDIR:-/tmp}/lasp-gpu.XXXXXX")
trap 'rm -rf "$work"' EXIT

# the project under its import name without installing it (same mapping as pyproject.toml)
mkdir -p "$work/path/lasp"
for entry in "$repo"/lasp/*; do ln -s "$entry" "$work/path/lasp/"; done
ln -s "$repo/shared" "$work/path/lasp/shared"
ln -s "$repo/services" "$work/path/lasp/services"
export PYTHONPATH="$work/path${PYTHONPATH:+:$PYTHONPATH}"
lasp() { "$py" -m lasp.cli "$@"; }

"$py" - <<'PY'
import torch
gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "none (training on CPU)"
print(f"torch {torch.__version__}; GPU: {gpu}", flush=True)
PY

cores=$(nproc)
echo "world: ${LASP_GPU_SCENES:-64} scenes x ${LASP_GPU_DURATION:-20} s (seed 12) on $cores cores"
lasp data synth --out "$work/train" --seed 12 --scenes "${LASP_GPU_SCENES:-64}" \
    --duration "${LASP_GPU_DURATION:-20}" --split-val 0 --workers "$cores" \
    >"$out/world.log" 2>&1 || { tail -n 20 "$out/world.log" >&2; exit 1; }

config="$work/train_config.json"
"$py" - "$repo/deploy/train/${LASP_GPU_CONFIG:-lasp_small_gpu.json}" "$config" <<'PY'
import json, os, sys
from lasp.shared.training.config import read_document  # its `extends` chain resolved
cfg = read_document(sys.argv[1])
for env, key, cast in (("LASP_GPU_STEPS", "steps", int), ("LASP_GPU_BATCH", "batch_size", int),
                       ("LASP_GPU_BUDGET_S", "time_budget_s", float),
                       ("LASP_GPU_PRECISION", "precision", str)):
    if os.environ.get(env):
        cfg[key] = cast(os.environ[env])
cfg["threads"] = min(cfg.get("threads", 8), os.cpu_count() or 1)
json.dump(cfg, open(sys.argv[2], "w"), indent=1)
PY
lasp train --data "$work/train" --config "$config" --out "$out" \
    --init "${LASP_GPU_INIT:-$repo/deploy/models/lasp_small.pt}" --no-progress \
    2>&1 | tee "$out/train.log"
[ -f "$out/model.pt" ] || { echo "gpu.sh: training wrote no model.pt" >&2; exit 1; }
echo "gpu.sh: wrote $out/model.pt"
