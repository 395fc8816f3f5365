"""LASP: a StreamPETR-style sparse query detector with continuous-time history and trajectories.

This package is the network: what builds and runs it, and nothing of how it is
trained (the losses, Hungarian matching, denoising targets and the `RecipeConfig`
live in shared/training/, which imports this package and never the reverse).
Modules, one job each: `config` (ModelConfig), `backbone` (ResNet-style encoder),
`position` (PETR 3D PE, sinusoidal codes), `decoder` (query decoder and its attention
mask), `memory` (memory queue), `temporal` (none / mln / ode alignment), `heads`
(class, box, velocity, attribute; dense aux head), `intention` (k-means intention
points, predictive trajectory head), `proposals` (dense-head peaks as queries),
`inputs` (frames and GT -> tensors), `outputs` (FrameOutput, DenseOutput,
DenoisingQueries), `detector` (LASPDetector), `decode` (outputs -> global Boxes),
`precision` (bf16 autocast), `checkpoint`.

Frames of reference. The model works in the ego frame of each frame (the
reference camera's ego pose, `frame.ego_to_global`); camera extrinsics are
re-expressed relative to it by `inputs.frame_arrays`. Box codes are
(x, y, z, log w, log l, log h, sin yaw, cos yaw, vx, vy). `decode_boxes`
turns one item's output into global-frame `Boxes` with trajectories
(N, num_modes, traj_steps, 2) at `cfg.traj_times` seconds after the frame.

Training loop (what `lasp train` does: shared/training/loop.py)::

    from lasp.shared.training.denoising import forward_clip
    from lasp.shared.training.losses import LASPCriterion
    from lasp.shared.training.recipe import RecipeConfig

    cfg = ModelConfig(...)                        # or ModelConfig.load(path)
    recipe = RecipeConfig(...)                    # loss, matching, denoising, targets
    points = compute_intention_points(Dataset(root, split="train"), cfg.num_modes,
                                      cfg.traj_horizon_s, seed=cfg_seed)
    model = LASPDetector(cfg, intention_points=points).train()
    criterion = LASPCriterion(cfg, recipe)
    for clip in clips:                            # T consecutive frames per item, any intervals
        frames = [make_batch([c[t] for c in clip_items], cfg) for t in range(T)]
        targets = [[frame_targets(ds, c[t], cfg, label_frame=...) for c in clip_items]
                   for t in range(T)]
        outputs, _ = forward_clip(model, frames, targets, recipe)  # memory empty per clip
        losses = criterion.clip(outputs, targets)  # dict: cls, box, attr, dn_cls, dn_box,
        losses["loss"].backward()                 #   traj, mode, dense, loss (weighted sum)
        clip_grad_norm_(...); optimiser.step()
    save_checkpoint(path, model, extra={"step": ..., "command": ...},
                    recipe=recipe.to_dict())

- Targets are ego-frame `FrameTargets` per item (`frame_targets` / `targets_from_boxes`:
  GT boxes inside `pc_range`, future xy at `cfg.traj_times` with validity).
  `forward_clip` draws each training frame's denoising queries from them
  (`make_denoising`) and passes them to `LASPDetector.forward_frame` with the recipe's
  `traj_train_topk` and `detach_memory`: the network reads no recipe.
- `recipe.forecast` (StreamYOLO-style "Forecasting" row) changes nothing in the network:
  the loop supervises frame t with the labels of the frame at t + tau, expressed in
  frame t's ego frame, i.e. `frame_targets(ds, frame_t, cfg, label_frame=frame_at(t+tau))`
  where tau is `recipe.forecast_tau_s`, or (0) the clip's own interval to its next frame.
- Random intervals between clip frames are welcome: every memory entry carries its own
  timestamp and ego pose, and is aligned from its time to now.
- `cfg.aux_dense` adds a per-pixel centre heatmap + depth head (training only unless
  `cfg.num_proposals`); `recipe.dn_groups` the DN query groups; loss weights are
  `recipe.loss_*`. Checkpoints store the recipe beside the config (`read_checkpoint`
  gives it back as a mapping, `Checkpoint.recipe`).

Streaming plugin (what the `lasp` detector plugin must do)::

    model, extra = load_checkpoint(path)          # eval mode, intention points restored
    memory = None                                 # or model.init_memory(1)
    def reset(): memory = None                    # scene change
    def detect(frame_input):                      # a FrameInput from the worker
        batch = make_batch([frame_input], model.cfg)          # resize, intrinsics, RGB
        out, memory = model.step(batch, memory)               # no autograd
        return decode_boxes(out, model.cfg.traj_times, score_threshold=0.05,
                            motion_gate=model.cfg.motion_gate)

`step` is `forward_frame` under `torch.inference_mode`; `FrameBatch.reset` (B,) also
clears memory per item. Inference gives trajectories (and so boxes) for the top
`cfg.traj_topk` queries by score. Threads are the caller's business
(`torch.set_num_threads`); everything follows `.to(device)`.
"""

from .checkpoint import (
    CHECKPOINT_VERSION,
    Checkpoint,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from .config import ModelConfig, tiny_config
from .decode import decode_boxes
from .detector import LASPDetector
from .inputs import (
    FrameBatch,
    FrameTargets,
    collate,
    frame_arrays,
    frame_targets,
    make_batch,
    targets_from_boxes,
)
from .intention import compute_intention_points
from .memory import MemoryQueue
from .outputs import DenoisingQueries, FrameOutput

__all__ = [
    "CHECKPOINT_VERSION",
    "Checkpoint",
    "DenoisingQueries",
    "FrameBatch",
    "FrameOutput",
    "FrameTargets",
    "LASPDetector",
    "MemoryQueue",
    "ModelConfig",
    "collate",
    "compute_intention_points",
    "decode_boxes",
    "frame_arrays",
    "frame_targets",
    "load_checkpoint",
    "make_batch",
    "read_checkpoint",
    "save_checkpoint",
    "targets_from_boxes",
    "tiny_config",
]
