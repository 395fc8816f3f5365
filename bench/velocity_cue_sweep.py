"""Does a checkpoint's velocity get better if the cue reaches farther? (no training needed)

The velocity cue (`heads.VelocityFromMotion`) associates each box with a memory entry
within a reach of 12 m/s x Δt, bounded above (4 m by default) and measured from where
the entry was. At Orin's 556 ms gaps that bound loses every object faster than ~7 m/s.
This streams a checkpoint offline over a dataroot at a profile's intervals once per
variant of the association (reach bound, gate at the entry's predicted position, the
oldest entry allowed), with the weights unchanged, and prints the offline metrics and
the velocity error of matched pairs per GT speed bin, so a setting can be chosen
before any training is spent on it.

    .venv/bin/python bench/velocity_cue_sweep.py --data data/val_s102 \\
        --checkpoint deploy/models/lasp_small.pt [--intervals orin] \\
        [--variant r4 --variant r8,pred --variant r8,pred,dt2]

A variant is comma-separated tokens: `rN` (reach bound N m), `pred` (gate at the
predicted position), `dtN` (oldest entry N s), `nogate` (decode without the motion
gate, which zeroes the velocity of boxes the attribute head calls standing), `gainX`
(the learned blend's gain forced to X: `gain1` is the raw displacement rate, `gain0` the
entry's own velocity), `nores` (the content residual dropped); the checkpoint's own
setting is `base`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import torch
from torch import nn

from lasp.shared.data.reader import Dataset
from lasp.shared.model import load_checkpoint
from lasp.shared.model.heads import VelocityFromMotion
from lasp.shared.training.evaluate import IntervalSpec, evaluate, set_threads

DEFAULT_VARIANTS = ("base", "r8", "r8,pred", "r8,pred,dt2")
COLUMNS = ("mAP", "NDS", "mATE", "mAVE", "minADE", "minFDE")


def parse_variant(text: str) -> dict[str, object]:
    """`r8,pred,dt2` -> the VelocityFromMotion attributes it sets."""
    out: dict[str, object] = {}
    for token in filter(None, text.split(",")):
        if token == "base":
            continue
        if token == "nogate":
            out["motion_gate"] = False
        elif token == "nores":
            out["no_residual"] = True
        elif token.startswith("gain"):
            out["gain"] = float(token[4:])
        elif token == "pred":
            out["gate_on_prediction"] = True
        elif token.startswith("r"):
            out["radius_max_m"] = float(token[1:])
        elif token.startswith("dt"):
            out["max_dt_s"] = float(token[2:])
        else:
            raise SystemExit(f"variant {text!r}: unknown token {token!r} "
                             "(rN, pred, dtN, gainX, nores, nogate, base)")
    return out


class ConstantLogit(nn.Module):
    """Stands in for the blend's gate MLP: the same gain for every query."""

    def __init__(self, gain: float) -> None:
        super().__init__()
        g = min(max(gain, 1e-6), 1 - 1e-6)
        self.logit = math.log(g / (1 - g))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.full((*x.shape[:-1], 1), self.logit, dtype=x.dtype, device=x.device)


def apply_variant(head: VelocityFromMotion, settings: dict[str, object]) -> None:
    """Set the association attributes, and the gain / residual overrides, on one head."""
    for key, value in settings.items():
        if key == "gain":
            head.gate = ConstantLogit(float(value))  # type: ignore[arg-type]
        elif key == "no_residual":
            head.register_forward_pre_hook(
                lambda _m, a: (a[0], a[1], torch.zeros_like(a[2]), a[3]))
        else:
            setattr(head, key, value)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--intervals", default="orin", help="a profile name or ms (lasp eval's SPEC)")
    ap.add_argument("--variant", action="append", default=None)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    set_threads(args.threads)
    ds = Dataset(args.data, split=None)
    spec = IntervalSpec.parse(args.intervals)
    results = {}
    for name in args.variant or DEFAULT_VARIANTS:
        model, _ = load_checkpoint(args.checkpoint)
        heads = [m for m in model.modules() if isinstance(m, VelocityFromMotion)]
        if not heads:
            raise SystemExit(f"{args.checkpoint}: the model has no velocity cue")
        settings = parse_variant(name)
        if "motion_gate" in settings:
            model.cfg = dataclasses.replace(model.cfg, motion_gate=settings.pop("motion_gate"))
        for head in heads:
            apply_variant(head, settings)
        entry = evaluate(model, ds, [spec])["intervals"][spec.label]
        results[name] = entry
        by_speed = entry["breakdown"].get("by_speed") or {}
        cells = "  ".join(f"{c} {entry.get(c, float('nan')):.3f}" for c in COLUMNS)
        print(f"{name:<16}{cells}", flush=True)
        for row, vals in by_speed.items():
            errs = " ".join(f"{k}={vals[k]:.2f}" for k in ("vel_err_mps", "pred_speed_mps")
                            if vals.get(k) is not None)
            print(f"    {row:<14}{vals['pairs']:>6} pairs  {errs}", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
