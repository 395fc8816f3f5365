"""`lasp data synth` writes the synthetic world; `lasp data info` describes any dataroot."""

from __future__ import annotations

import argparse
import json
import os
import sys


def register(sub: argparse._SubParsersAction) -> None:
    data = sub.add_parser("data", help="generate or inspect nuScenes-layout dataroots")
    dsub = data.add_subparsers(dest="data_command", metavar="ACTION", required=True)

    synth = dsub.add_parser("synth", help="write the procedurally generated driving world")
    synth.add_argument("--out", required=True, help="dataroot folder to write")
    synth.add_argument("--scenes", type=int, default=4)
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--duration", type=float, default=20.0, help="seconds per scene")
    synth.add_argument("--width", type=int, default=320)
    synth.add_argument("--height", type=int, default=180)
    synth.add_argument("--split-val", type=float, default=0.25, help="fraction of scenes for val")
    synth.add_argument(
        "--keyframe-every",
        type=int,
        default=1,
        help="annotate every Nth sweep (1: all, ASAP-style 12 Hz; 6: nuScenes 2 Hz)",
    )
    synth.add_argument("--version", default="v1.0-trainval")
    synth.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    synth.add_argument(
        "--write-ids",
        action="store_true",
        help="also write instance-id masks under ids/ (agent index + 1 per pixel)",
    )
    synth.add_argument("--force", action="store_true", help="write into a non-empty folder")
    synth.set_defaults(func=_synth)

    info = dsub.add_parser("info", help="print scenes, frames, cameras, classes and duration")
    info.add_argument("dataroot")
    info.add_argument("--version", default=None)
    info.add_argument(
        "--motion",
        action="store_true",
        help="also measure constant-velocity extrapolation error of moving agents",
    )
    info.add_argument("--json", action="store_true", help="print JSON instead of a table")
    info.set_defaults(func=_info)


def _synth(args: argparse.Namespace) -> int:
    from ..shared.synth.generate import SynthConfig, generate

    if os.path.isdir(args.out) and os.listdir(args.out) and not args.force:
        print(f"error: {args.out} is not empty (use --force to write into it)", file=sys.stderr)
        return 2
    cfg = SynthConfig(
        out=args.out,
        scenes=args.scenes,
        seed=args.seed,
        duration=args.duration,
        width=args.width,
        height=args.height,
        split_val=args.split_val,
        keyframe_every=args.keyframe_every,
        version=args.version,
        workers=args.workers,
        write_ids=args.write_ids,
    )
    try:
        summary = generate(
            cfg, progress=sys.stderr.isatty() or bool(os.environ.get("LASP_PROGRESS"))
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    per = summary["seconds_per_scene"]
    print(
        f"wrote {args.scenes} scenes to {args.out} in {summary['seconds_total']:.1f} s "
        f"({sum(per) / len(per):.1f} s per scene)"
    )
    return 0


def _info(args: argparse.Namespace) -> int:
    from ..shared.data.errors import DatasetError
    from ..shared.data.info import describe, format_description

    try:
        desc = describe(args.dataroot, args.version, motion=args.motion)
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(desc, indent=1) if args.json else format_description(desc))
    return 0
