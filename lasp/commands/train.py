"""`lasp train --data DIR [--config FILE] [--out DIR] [--resume]`: train the LASP model.

Under torchrun (`torchrun --nproc_per_node N --no-python lasp train ...`) each process is
one rank of a data-parallel run (shared/training/distributed.py); rank 0 prints the
summary."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from . import error


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the LASP detector on a dataroot's train split")
    p.add_argument("--data", default=None, help="dataroot (default: the config's `data`)")
    p.add_argument("--config", default=None, help="TrainConfig file (.json or .yaml)")
    p.add_argument("--out", default="runs/train", help="folder for checkpoints and the log")
    p.add_argument("--resume", action="store_true",
                   help="continue from OUT/checkpoint_last.pt (its config unless --config)")
    p.add_argument("--steps", type=int, default=None, help="override the config's step count")
    p.add_argument("--until", type=int, default=None, metavar="STEP",
                   help="stop after this step; the lr schedule stays that of the full run")
    p.add_argument("--init", default=None, metavar="CHECKPOINT",
                   help="start from another run's weights (new modules start fresh)")
    p.add_argument("--reinit", nargs="+", default=(), metavar="MODULE",
                   help="with --init: modules to start fresh anyway (e.g. temporal)")
    p.add_argument("--backbone-weights", default=None, metavar="FILE",
                   help="ImageNet ResNet-50 state dict (torchvision's keys) for a new run's "
                        "encoder (model backbone resnet50)")
    p.add_argument("--threads", type=int, default=None, help="override the config's threads")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from lasp.shared.data.errors import DatasetError
    from lasp.shared.model.resnet import BackboneWeightsError
    from lasp.shared.training.config import TrainConfig, TrainConfigError

    out = Path(args.out)
    try:
        if args.config:
            cfg = TrainConfig.load(args.config)
        elif args.resume:
            cfg = _config_of_checkpoint(out / "checkpoint_last.pt")
        else:
            cfg = TrainConfig()
        if args.steps is not None:
            cfg = replace(cfg, steps=args.steps)
        if args.threads is not None:
            cfg = replace(cfg, threads=args.threads)
    except TrainConfigError as exc:
        return error(str(exc))
    data = args.data or cfg.data
    if not data:
        return error("no dataroot: pass --data DIR (or set `data` in the config)")
    if not Path(data).is_dir():
        return error(f"{data}: no such dataroot")
    from lasp.shared.training.loop import train

    command = "lasp " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    try:
        if args.init and args.resume:
            return error("--init starts a new run; --resume continues one: pick one")
        if args.reinit and not args.init:
            return error("--reinit needs --init")
        if args.init and not Path(args.init).is_file():
            return error(f"{args.init}: no such checkpoint")
        if args.backbone_weights and args.resume:
            return error("--backbone-weights initialises a new run; --resume continues one")
        if args.backbone_weights and not Path(args.backbone_weights).is_file():
            return error(f"{args.backbone_weights}: no such file")
        summary = train(cfg, data, out, resume=args.resume, progress=not args.no_progress,
                        command=command, init=args.init, until=args.until,
                        reinit=tuple(args.reinit), backbone_weights=args.backbone_weights)
    except (TrainConfigError, DatasetError, BackboneWeightsError) as exc:
        return error(str(exc))
    except ValueError as exc:  # e.g. scenes too short for the clip length
        return error(str(exc).splitlines()[0])
    summary.pop("last", None)
    if summary["rank"] == 0:
        print(json.dumps(summary, indent=1))
    return 0


def _config_of_checkpoint(path: Path):
    """The TrainConfig a checkpoint was trained with (for a bare --resume)."""
    from lasp.shared.training.config import TrainConfig, TrainConfigError

    if not path.is_file():
        raise TrainConfigError(f"{path}: no checkpoint to resume from")
    import torch

    extra = torch.load(path, map_location="cpu", weights_only=True).get("extra", {})
    if "train_config" not in extra:
        raise TrainConfigError(f"{path}: holds no training config; pass --config")
    return TrainConfig.from_json(extra["train_config"])
