#!/usr/bin/env bash
# The stage-4 ablation (docs/training_log.md): from the stage-4a checkpoint (stage 4 stopped
# at step 900), on the seed-11 world.   bash deploy/train/ablation4.sh [SEEDS...]
exec bash "$(dirname "$0")/ablation.sh" ablation4 runs/lasp_stage4a/checkpoint_last.pt \
    data/train_s11 "$@"
