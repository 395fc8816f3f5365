"""`lasp eval --data DIR --checkpoint FILE [--split val] [--interval-ms ...]`: offline metrics
of a LASP checkpoint at regular and irregular frame intervals, plus minADE/minFDE."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from lasp.shared.settings import PRECISIONS

from . import error

DEFAULT_INTERVALS = ("83", "orin")
# the query groups `--ablate` may mask (shared/model/detector.py ABLATIONS; kept here so the
# parser does not import torch)
ABLATIONS = ("proposals", "propagated", "temporal-keys")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="offline nuScenes and trajectory metrics of a checkpoint")
    p.add_argument("--data", required=True, help="dataroot")
    p.add_argument("--checkpoint", required=True, help="LASP checkpoint (.pt)")
    p.add_argument("--split", default="val", help="split to evaluate ('all': every scene)")
    p.add_argument(
        "--interval-ms", nargs="+", default=list(DEFAULT_INTERVALS), metavar="SPEC",
        help="frame intervals: a number of ms (regular, rounded to whole sweeps) or a latency "
             "profile name/path for irregular intervals (default: 83 orin)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the irregular intervals")
    p.add_argument("--score-threshold", type=float, default=0.0)
    p.add_argument("--threads", type=int, default=None, help="default: the usable CPUs")
    p.add_argument("--precision", choices=PRECISIONS, default="fp32",
                   help="inference precision (bf16: autocast on the CPU's bf16 units)")
    p.add_argument("--no-memory", action="store_true",
                   help="every frame alone, from an empty memory (no propagated queries, no "
                        "velocity cue): with the default run, what the temporal path is worth")
    p.add_argument("--ablate", nargs="+", default=(), choices=ABLATIONS, metavar="GROUP",
                   help="diagnostics: mask query groups out of every frame: proposals (the "
                        "dense heatmap peaks), propagated (the memory's queries; the memory "
                        "stays as keys), temporal-keys (the older memory entries as keys)")
    p.add_argument("--diagnose", action="store_true",
                   help="also report which query group finds each true positive and how far "
                        "the propagated anchors move against the true motion, per speed bin")
    p.add_argument("--diagnose-score", type=float, default=0.3, metavar="SCORE",
                   help="--diagnose counts boxes and memory entries scoring at least this")
    p.add_argument("--json", default=None, help="also write the metrics JSON to this file")
    p.add_argument("--table", action="store_true", help="print a table instead of JSON")
    p.set_defaults(func=_eval)


def _eval(args: argparse.Namespace) -> int:
    from lasp.shared.data.errors import DatasetError
    from lasp.shared.data.reader import Dataset
    from lasp.shared.profiles import ProfileError

    if not Path(args.checkpoint).is_file():
        return error(f"{args.checkpoint}: no such checkpoint")
    if not Path(args.data).is_dir():
        return error(f"{args.data}: no such dataroot")
    from lasp.shared.training.evaluate import (
        IntervalSpec,
        evaluate,
        format_breakdown,
        format_table,
        set_threads,
    )

    try:
        specs = [IntervalSpec.parse(s) for s in args.interval_ms]
        ds = Dataset(args.data, split=None if args.split == "all" else args.split)
    except (ValueError, ProfileError, DatasetError) as exc:
        return error(str(exc).splitlines()[0])
    if not ds.scenes:
        return error(f"{args.data}: split {args.split!r} has no scenes")
    set_threads(args.threads)
    from lasp.shared.model import load_checkpoint

    try:
        model, extra = load_checkpoint(args.checkpoint)
    except (ValueError, KeyError, RuntimeError, OSError) as exc:
        return error(f"{args.checkpoint}: {str(exc).splitlines()[0]}")
    if args.ablate and args.no_memory and set(args.ablate) - {"proposals"}:
        return error("--no-memory has no propagated queries or memory keys to --ablate")
    model.ablate = frozenset(args.ablate)
    report = evaluate(model, ds, specs, seed=args.seed, score_threshold=args.score_threshold,
                      precision=args.precision, carry_memory=not args.no_memory)
    report |= {"checkpoint": str(args.checkpoint), "step": extra.get("step"),
               "split": args.split, "temporal": model.cfg.temporal,
               "ablate": sorted(args.ablate)}
    tables = [format_table(report), format_breakdown(report)]
    if args.diagnose:
        from lasp.shared.training.diagnostics import format_diagnostics, memory_diagnostics

        report["diagnostics"] = {s.label: memory_diagnostics(model, ds, s, seed=args.seed,
                                                        score_floor=args.diagnose_score)
                                 for s in specs}
        tables += [format_diagnostics(d) for d in report["diagnostics"].values()]
    text = json.dumps(report, indent=1, default=float)
    if args.json:
        Path(args.json).write_text(text + "\n")
    print("\n\n".join(tables) if args.table else text)
    return 0
