"""The LASP training loop: clips with jittered intervals, AdamW + warmup/cosine, clipping,
periodic resumable checkpoints and a per-step JSONL log. The network is built from
`TrainConfig.model`; `TrainConfig.recipe` gives the targets (forecast), the model's
training-time forward (`denoising.forward_clip`: denoising queries, traj_train_topk,
detach_memory) and the criterion.

Everything a resumed run needs is in `checkpoint_last.pt` (weights, intention
points, optimiser, torch RNG, step, the TrainConfig; the lr schedule is a pure
function of the step and the config); the clips of a
step are a function of (seed, step), so stopping and resuming draws the same data
an uninterrupted run would. `model.pt` is the same network without the training
state: the small file to ship and to give the `lasp` plugin.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from ..classes import DETECTION_CLASSES
from ..data.reader import Dataset
from ..model import (
    LASPDetector,
    ModelConfig,
    compute_intention_points,
    frame_targets,
    load_checkpoint,
    make_batch,
    read_checkpoint,
    save_checkpoint,
)
from ..model.memory import MemoryQueue
from ..model.precision import compute_precision, outputs_to_float
from ..model.resnet import load_backbone_weights
from ..progress import progress_bar
from .class_balance import class_annotation_counts, class_balanced_weights
from .config import TrainConfig, TrainConfigError
from .denoising import ClipForward
from .distributed import DistContext, item_seeds, rank_seed, rng_state, set_rng_state
from .loader import StepOrders, StepTensors, step_loader
from .losses import LASPCriterion
from .recipe import RecipeConfig
from .sampling import Clip, ClipSampler, clip_frames
from .streaming import StreamSampler, StreamWindow

LAST = "checkpoint_last.pt"
MODEL = "model.pt"
LOG = "train_log.jsonl"
# ModelConfig fields that change how outputs are decoded, not the network or its training
DECODING_ONLY = frozenset({"motion_gate"})


def with_class_balance(cfg: TrainConfig, ds: Dataset, quiet: bool = False) -> RecipeConfig:
    """The recipe with the class weights `cfg.class_balance` asks for, from `ds`
    (printed unless `quiet`: the ranks of a data-parallel run but the first)."""
    recipe = cfg.recipe
    if cfg.class_balance <= 0:
        return recipe
    counts = class_annotation_counts(ds, cfg.model.num_classes)
    weights = class_balanced_weights(counts, cfg.class_balance)
    if recipe.class_weights and tuple(recipe.class_weights) != weights:
        raise TrainConfigError(f"recipe class_weights {list(recipe.class_weights)} differ from "
                               f"those class_balance {cfg.class_balance} gives: {list(weights)}")
    if not quiet:
        print("class weights (boxes): " + ", ".join(
            f"{c} {w:.2f} ({n})" for c, w, n in zip(DETECTION_CLASSES, weights, counts,
                                                    strict=False)), file=sys.stderr)
    return dataclasses.replace(recipe, class_weights=weights)


def lr_factor(step: int, warmup: int, total: int, min_ratio: float) -> float:
    """Multiplier of the base lr at `step` (0-based): linear warmup, then cosine decay."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    span = max(1, total - warmup)
    progress = min(1.0, (step - warmup) / span)
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW with weight decay on weight matrices only (not norms, biases, embeddings' scales)."""
    decay, no_decay = [], []
    for _, p in sorted(model.named_parameters()):
        if p.requires_grad:
            (decay if p.ndim >= 2 else no_decay).append(p)
    return torch.optim.AdamW(
        [{"params": decay, "weight_decay": cfg.weight_decay},
         {"params": no_decay, "weight_decay": 0.0}],
        lr=cfg.lr, eps=cfg.adam_eps,
    )


def clip_tensors(ds: Dataset, clips: list[Clip], model_cfg: ModelConfig,
                 recipe: RecipeConfig | None = None) -> tuple[list, list]:
    """FrameBatches [t] and targets [t][b] of a batch of clips; with the recipe's
    `forecast`, the targets are the labels of the clips' label frames."""
    recipe = recipe or RecipeConfig()
    frames = [make_batch(col, model_cfg) for col in clip_frames(clips)]
    targets = [
        [frame_targets(ds, c.frames[t], model_cfg,
                       label_frame=c.labels[t] if recipe.forecast else None,
                       visible_only=recipe.visible_targets)
         for c in clips]
        for t in range(len(clips[0].frames))
    ]
    return frames, targets


def window_tensors(ds: Dataset, window: StreamWindow, model_cfg: ModelConfig,
                   recipe: RecipeConfig) -> tuple[list, list]:
    """FrameBatches [t] (reset where an item starts a segment) and targets [t][b] of a
    streaming window."""
    frames = [make_batch(row, model_cfg, reset=flags)
              for row, flags in zip(window.frames, window.reset, strict=True)]
    targets = [[frame_targets(ds, f, model_cfg, visible_only=recipe.visible_targets)
                for f in row] for row in window.frames]
    return frames, targets


def memory_state(memory: MemoryQueue | None) -> dict | None:
    """The carried memory as plain tensors (for the checkpoint of a streaming run)."""
    if memory is None:
        return None
    return {f: getattr(memory, f).detach().cpu() for f in MemoryQueue.__dataclass_fields__}


def memory_from_state(state: dict | None, device: torch.device) -> MemoryQueue | None:
    if state is None:
        return None
    return MemoryQueue(**{f: state[f].to(device) for f in MemoryQueue.__dataclass_fields__})


def _truncate_log(path: Path, step: int) -> None:
    """Keep log lines up to `step` (the resumed checkpoint's): later ones are redone."""
    if not path.is_file():
        return
    keep = [ln for ln in path.read_text().splitlines() if ln and json.loads(ln)["step"] <= step]
    path.write_text("".join(ln + "\n" for ln in keep))


def init_from_checkpoint(model: LASPDetector, path: str | Path, reinit: tuple[str, ...] = ()
                         ) -> list[str]:
    """Copy matching weights (intention points included: a buffer) of a checkpoint into `model`.

    Returns the modules left at their fresh initialisation: absent from the
    checkpoint, of a different shape, or asked for in `reinit`.
    """
    source, _ = load_checkpoint(path)
    theirs = source.state_dict()
    ours = model.state_dict()
    modules = dict(model.named_modules())
    unknown = [r for r in reinit if r not in modules]
    if unknown:
        raise TrainConfigError(f"--reinit: the model has no module {unknown}")
    skip = tuple(r + "." for r in reinit)
    keep = {k: v for k, v in theirs.items()
            if k in ours and ours[k].shape == v.shape and not k.startswith(skip)}
    model.load_state_dict(keep, strict=False)
    return sorted({k.rsplit(".", 1)[0] for k in ours if k not in keep})


def resolve_device(name: str) -> torch.device:
    """The training device a config names; "auto" takes a CUDA GPU when one is usable."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise TrainConfigError(f"device {name!r}: this torch build sees no CUDA GPU")
    return device


def training_step(
    model: LASPDetector, criterion: LASPCriterion, opt: torch.optim.Optimizer, frames: list,
    targets: list, precision: str, grad_clip: float, device: torch.device | str = "cpu",
    memory: MemoryQueue | None = None, *, runner: torch.nn.Module | None = None,
    item_seeds: list[list[int]] | None = None, ctx: DistContext | None = None,
    scaler: torch.amp.GradScaler | None = None,
) -> tuple[dict[str, torch.Tensor], float, bool, MemoryQueue]:
    """Forward (in `precision`) from `memory` (None: empty), fp32 loss, clipped update;
    (losses, grad norm, finite, the memory after the last frame, detached). The forward
    pass draws its denoising queries (from `item_seeds` where given) and switches from the
    criterion's recipe.

    `runner` is the clip forward to call (ClipForward, DDP-wrapped on several processes;
    None: `model`'s own), `ctx` the processes: a non-finite loss on any rank skips the
    update on every rank (it would poison AdamW's moments, and the ranks must agree).
    `scaler` (fp16) scales the loss before the backward pass and unscales the gradients
    before clipping; a step whose scaled gradients overflow is skipped by the scaler
    (the same on every rank: their gradients are all-reduced) and the scale lowered.
    """
    ctx = ctx or DistContext()
    run = runner if runner is not None else ClipForward(model, criterion.recipe)
    with compute_precision(precision, device):
        outputs, memory = run(frames, targets, memory, item_seeds)
    losses = criterion.clip([outputs_to_float(o) for o in outputs], targets)
    opt.zero_grad(set_to_none=True)
    finite = not ctx.any(not bool(torch.isfinite(losses["loss"])))
    grad_norm = float("nan")
    if finite and scaler is not None:
        scaler.scale(losses["loss"]).backward()
        scaler.unscale_(opt)
        grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip))
        scaler.step(opt)
        scaler.update()
    elif finite:
        losses["loss"].backward()  # under DDP: the gradient all-reduce (mean over ranks)
        grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip))
        opt.step()
    return losses, grad_norm, finite, outputs_to_float(memory.detach())


def gather_memory(ctx: DistContext, memory: MemoryQueue | None) -> dict | None:
    """The carried memory of the whole batch (every rank's items, in rank order) as plain
    CPU tensors: a checkpoint of a streaming run holds every item's memory."""
    parts = ctx.gather(memory_state(memory))
    if parts[0] is None:
        return None
    return {f: torch.cat([p[f] for p in parts]) for f in MemoryQueue.__dataclass_fields__}


def shard_memory(state: dict | None, which: slice, device: torch.device) -> MemoryQueue | None:
    """This rank's items of a saved whole-batch memory."""
    if state is None:
        return None
    return memory_from_state({f: v[which] for f, v in state.items()}, device)


def train(
    cfg: TrainConfig,
    data: str | Path,
    out: str | Path,
    resume: bool = False,
    progress: bool = True,
    command: str = "",
    on_step: Callable[[dict], None] | None = None,
    init: str | Path | None = None,
    until: int | None = None,
    reinit: tuple[str, ...] = (),
    backbone_weights: str | Path | None = None,
) -> dict:
    """Train to `cfg.steps` (or stop after step `until` of that schedule); returns a summary.

    `init` starts a new run from another run's weights (staged training): modules
    the checkpoint lacks or whose shapes differ start fresh and are listed, and the
    modules named in `reinit` (e.g. "temporal", for an ablation) are re-drawn.
    `backbone_weights` (a new run) loads an ImageNet state dict in torchvision's key
    layout into the image encoder (shared/model/resnet.py).

    Under torchrun (WORLD_SIZE > 1) this is one rank of a DistributedDataParallel run
    (shared/training/distributed.py): `cfg.batch_size` is the batch of all ranks together,
    each rank trains on its share, rank 0 logs and writes the checkpoints.
    """
    device = resolve_device(cfg.device)
    ctx = DistContext.from_environment(device)
    try:
        if ctx.distributed and device.type == "cuda":  # one GPU per process
            device = torch.device("cuda", ctx.local_rank)
            torch.cuda.set_device(device)
        return _train(cfg, data, Path(out), resume, progress and ctx.is_main, command,
                      on_step, init, until, reinit, backbone_weights, device, ctx)
    finally:
        ctx.close()


def _train(cfg: TrainConfig, data: str | Path, out: Path, resume: bool, progress: bool,
           command: str, on_step: Callable[[dict], None] | None, init: str | Path | None,
           until: int | None, reinit: tuple[str, ...], backbone_weights: str | Path | None,
           device: torch.device, ctx: DistContext) -> dict:
    main = ctx.is_main
    share = ctx.shard(cfg.batch_size)  # raises where the batch does not split evenly
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads)
    ds = Dataset(data, split=cfg.split)
    mcfg = cfg.model
    recipe = cfg.recipe = with_class_balance(cfg, ds, quiet=not main)
    if cfg.stream:
        stream = StreamSampler(ds, cfg.intervals, cfg.batch_size, cfg.segments_per_scene)
    else:
        sampler = ClipSampler(ds, cfg.clip_len, cfg.intervals, recipe.forecast,
                              recipe.forecast_tau_s)
    memory: MemoryQueue | None = None  # streaming: carried from step to step (this rank's)
    last = out / LAST
    start = 0
    if resume:
        if not last.is_file():
            raise TrainConfigError(f"{last}: no checkpoint to resume from")
        ck = read_checkpoint(last)  # a flat (pre-split) config splits the same
        model, extra = ck.model, ck.extra
        differ = set()
        for saved, wanted in ((model.cfg.to_dict(), mcfg.to_dict()),
                              (RecipeConfig.from_dict(ck.recipe).to_dict(), recipe.to_dict())):
            differ |= {k for k, v in wanted.items() if saved.get(k) != v}
        if differ - DECODING_ONLY:
            names = ", ".join(sorted(differ - DECODING_ONLY))
            raise TrainConfigError(f"{last}: its model config or recipe differs from the "
                                   f"training config in {names}")
        model.cfg = mcfg  # fields that only change decoding may be switched on resume
        start = int(extra["step"])
    else:
        torch.manual_seed(cfg.seed)
        if init is not None:  # its intention points come with its weights
            model = LASPDetector(mcfg)
            fresh = init_from_checkpoint(model, init, reinit)
            if fresh and main:
                print(f"from {init}: fresh {', '.join(fresh)}", file=sys.stderr)
        else:
            # rank 0's k-means; DDP hands its buffers (and weights) to the other ranks
            points = (compute_intention_points(ds, mcfg.num_modes, mcfg.traj_horizon_s,
                                               seed=cfg.seed, frame_stride=cfg.intention_stride)
                      if main else None)
            model = LASPDetector(mcfg, intention_points=points)
        weights = backbone_weights or cfg.backbone_weights
        if weights is not None:
            report = load_backbone_weights(model.backbone, weights)
            if main:
                print(f"backbone weights {weights}: {report}", file=sys.stderr)
    model.to(device)
    if cfg.frozen_bn:
        model.backbone.freeze_batch_norm()
    model.train()
    if main and ctx.distributed:
        print(f"world size {ctx.world_size} ({ctx.backend}): {share.stop - share.start} of "
              f"the batch of {cfg.batch_size} per rank, on {device}", file=sys.stderr)
    runner: torch.nn.Module = ClipForward(model, recipe)
    if ctx.distributed:
        from torch.nn.parallel import DistributedDataParallel

        if model.backbone.channels_last:  # weights in the layout of their gradients, so
            model.backbone.to(memory_format=torch.channels_last)  # DDP's buckets match them
        # every parameter takes part in every step (an empty memory is masked, not skipped;
        # a loss with nothing to supervise is an empty sum), so DDP's check that each
        # gradient arrived stays on: find_unused_parameters would only hide a real gap
        runner = DistributedDataParallel(
            runner, device_ids=[device.index] if device.type == "cuda" else None)
        torch.manual_seed(rank_seed(cfg.seed, ctx.rank))  # the ranks' draws differ
    criterion = LASPCriterion(model.cfg, recipe, counts=ctx.normalizer)
    opt = make_optimizer(model, cfg)
    scaler = torch.amp.GradScaler(device.type) if cfg.precision == "fp16" else None
    elapsed = 0.0
    if resume:
        opt.load_state_dict(extra["optimizer"])
        if scaler is not None and extra.get("grad_scaler"):
            scaler.load_state_dict(extra["grad_scaler"])
        _restore_rng(extra, ctx, device, cfg.seed, start)
        elapsed = float(extra.get("elapsed_s", 0.0))
        if cfg.stream:
            if "stream" not in extra:
                raise TrainConfigError(f"{last}: written by a clip run, it has no stream "
                                       "state to continue")
            stream.load_state_dict(extra["stream"])
            memory = shard_memory(extra.get("memory"), share, device)
        if main:
            _truncate_log(out / LOG, start)
    elif main:
        (out / LOG).write_text("")
    if main:
        cfg.save(out / "train_config.json")

    def extra_state(step: int, full: bool) -> dict:
        """The checkpoint's extra; with `full` (a collective: every rank calls it) the
        optimiser, every rank's RNG and the sampler and memory of the whole batch."""
        base = {"step": step, "command": command, "data": str(data), "elapsed_s": elapsed,
                "train_config": cfg.to_json(), "world_size": ctx.world_size}
        if full:
            rngs = ctx.gather(rng_state(device))
            base |= {"optimizer": opt.state_dict(), "torch_rng": rngs[0]["cpu"],
                     "rng": rngs}
            if scaler is not None:
                base["grad_scaler"] = scaler.state_dict()
            if cfg.stream:  # the sampler as the step's order left it (the loader runs ahead)
                base |= {"stream": stream_state, "memory": gather_memory(ctx, memory)}
        return base

    stop = cfg.steps if until is None else min(cfg.steps, until)
    if stop <= start:
        raise TrainConfigError(f"nothing to do: the run is at step {start}, asked to stop at "
                               f"{stop}")
    stream_state = stream.state_dict() if cfg.stream else None
    orders = StepOrders(ds, stream if cfg.stream else sampler, cfg.seed, cfg.batch_size,
                        cfg.clip_len, share, start, stop, recipe.forecast)
    batches = iter(step_loader(orders, StepTensors(ds, mcfg, recipe), cfg.workers,
                               cfg.prefetch, pin_memory=device.type == "cuda"))
    bar = progress_bar(total=stop, initial=start, disable=not progress, unit="step",
                       dynamic_ncols=True)
    record: dict = {}
    run_t0 = time.perf_counter()
    skipped = 0
    timed: list[float] = []
    with contextlib.ExitStack() as stack:
        log = stack.enter_context((out / LOG).open("a")) if main else None
        for step in range(start, stop):
            t0 = time.perf_counter()
            # the schedule is a function of the step, so a resumed run (even one given more
            # steps, i.e. a longer cosine) continues on the schedule of its own config
            lr = cfg.lr * lr_factor(step, cfg.warmup_steps, cfg.steps, cfg.min_lr_ratio)
            for group in opt.param_groups:
                group["lr"] = lr
            # the whole batch is drawn on every rank, each decodes its share (loader.py)
            batch = next(batches).to(device)
            order = batch.order
            assert order.step == step, (order.step, step)
            frames, targets = batch.frames, batch.targets
            stream_state = order.stream_state
            seeds = (item_seeds(cfg.seed, step, len(frames), range(share.start, share.stop))
                     if cfg.per_item_noise else None)
            losses, grad_norm, finite, carried = training_step(
                model, criterion, opt, frames, targets, cfg.precision, cfg.grad_clip, device,
                memory, runner=runner, item_seeds=seeds, ctx=ctx, scaler=scaler)
            if cfg.stream:
                memory = carried
            skipped += not finite
            dt = time.perf_counter() - t0
            elapsed += dt
            timed.append(dt)
            record = {"step": step + 1, "lr": lr, "grad_norm": grad_norm, "seconds": dt,
                      "skipped": not finite,
                      "gaps": order.gaps}
            if ctx.distributed:
                record["world_size"] = ctx.world_size
            if cfg.stream:
                record["frames"] = order.frames
                record["reset"] = order.full_reset
            # each rank's loss is its share of the whole batch's: their mean is that loss
            record |= ctx.mean_metrics({k: float(v.detach()) for k, v in losses.items()})
            if log is not None:
                log.write(json.dumps(record) + "\n")
                log.flush()
            bar.set_postfix({k: f"{record[k]:.3f}" for k in losses if k in record}, refresh=False)
            bar.update(1)
            if on_step is not None and main:
                on_step(record)
            # every rank stops at the same step (rank 0's clock could run past first)
            out_of_time = ctx.any(0 < cfg.time_budget_s <= time.perf_counter() - run_t0)
            if out_of_time:
                stop = step + 1
            if (step + 1) % cfg.checkpoint_every == 0 or step + 1 == stop:
                state = extra_state(step + 1, full=True)
                if main:
                    save_checkpoint(last, model, state, recipe=recipe.to_dict())
            if out_of_time:
                if main:
                    print(f"time budget of {cfg.time_budget_s:.0f} s spent: stopped after "
                          f"step {stop} of {cfg.steps}", file=sys.stderr)
                break
    bar.close()
    if main:
        save_checkpoint(out / MODEL, model, extra_state(stop, full=False), half=True,
                        recipe=recipe.to_dict())
    ctx.barrier()  # no rank leaves before rank 0's files are written
    return {
        "steps": stop,
        "started_at": start,
        "skipped": skipped,
        "seconds_per_step": float(np.median(timed)) if timed else None,
        "elapsed_s": elapsed,
        "world_size": ctx.world_size,
        "rank": ctx.rank,
        "last": record,
        "checkpoint": str(last),
        "model": str(out / MODEL),
    }


def _restore_rng(extra: dict, ctx: DistContext, device: torch.device, seed: int,
                 step: int) -> None:
    """This rank's RNG as the checkpoint saved it (CPU, and CUDA where there is one).

    A checkpoint of another number of processes has no state for this rank: the data
    and the denoising noise (with per_item_noise) are functions of the step and resume
    exactly, but torch's own draws (dropout) start from a seed of (seed, step, rank)."""
    rngs = extra.get("rng")
    if rngs is None:  # written before data-parallel training: the CPU state of its one rank
        rngs = [{"cpu": extra["torch_rng"]}]
    if len(rngs) == ctx.world_size:
        set_rng_state(rngs[ctx.rank], device)
        return
    if ctx.is_main:
        print(f"resume: the checkpoint holds the RNG of {len(rngs)} processes, this run has "
              f"{ctx.world_size}: torch's generators are seeded afresh", file=sys.stderr)
    torch.manual_seed(rank_seed(seed + step, ctx.rank))
