"""How well can a checkpoint's own detections measure velocity? (evidence for the velocity cue)

Streams a LASP checkpoint over scenes of a dataroot at a fixed frame stride; for
every confident box (score > 0.3) within 1 m of a GT box with a known velocity, it
associates the box with a memory entry whose age is in [min, max] seconds by the
velocity cue's rule (`heads.associate`: the nearest, or the oldest in reach), and
compares the observed displacement rate with the GT velocity. Reported per age window, for moving
(> 1 m/s) and static objects: median GT speed, observed speed, observed-velocity
error and the model's predicted speed. If the observed error of static objects is
as large as typical speeds, per-frame localisation jitter (not the cue) limits
velocity, and the gate rightly learns to ignore the observation.

    .venv/bin/python bench/velocity_observability.py --data data/eval_s101 \
        --checkpoint runs/lasp_stage4/model.pt [--scenes 2] [--stride 3] [--frames 40]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import lasp.shared.model.heads as heads
from lasp.shared.data.reader import Dataset
from lasp.shared.model import frame_targets, load_checkpoint, make_batch

WINDOWS = ((0.04, 0.7), (0.04, 1.0), (0.45, 1.0))


def collect(model, ds: Dataset, scenes: int, stride: int, frames: int,
            window: tuple[float, float], prefer_longest: bool = False) -> np.ndarray:
    cfg = model.cfg
    captured: dict = {}
    hook = model.heads[-1].motion.register_forward_hook(
        lambda m, args, out: captured.update(cue=args[3], centre=args[1]))
    heads.MOTION_CUE_MIN_DT_S = window[0]  # the model's own cue reads it too
    rows = []
    try:
        for scene in ds.scenes[:scenes]:
            mem = None
            for f in scene.frames[::stride][:frames]:
                out, mem = model.step(make_batch([f], cfg), mem)
                t = frame_targets(ds, f, cfg)
                if len(t) == 0:
                    continue
                c = captured["centre"][0, :, :2].float()
                pc, _, dt, found = heads.associate(c[None], captured["cue"], window[1],
                                                   prefer_longest)
                obs = (c - pc[0]) / dt[0].clamp(min=heads.MOTION_CUE_MIN_DT_S)[:, None]
                dmin, gi = torch.cdist(c, t.center[:, :2]).min(1)
                gv = t.velocity[gi]
                ok = (out.scores()[0] > 0.3) & (dmin < 1.0) & torch.isfinite(gv).all(-1) \
                    & found[0]
                pred = out.code[-1, 0, :, 8:10]
                rows.append(torch.stack([gv.norm(dim=-1), obs.norm(dim=-1),
                                         (obs - gv).norm(dim=-1), pred.norm(dim=-1)], -1)[ok])
    finally:
        hook.remove()
        heads.MOTION_CUE_MIN_DT_S = WINDOWS[0][0]
    return torch.cat(rows).numpy() if rows else np.zeros((0, 4))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--scenes", type=int, default=2)
    ap.add_argument("--stride", type=int, default=3, help="sweeps between frames (3: 250 ms)")
    ap.add_argument("--frames", type=int, default=40, help="frames per scene")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model, _ = load_checkpoint(args.checkpoint)
    if model.heads[-1].motion is None:
        raise SystemExit(f"{args.checkpoint}: the model has no velocity cue (velocity_cue off)")
    ds = Dataset(args.data)
    print(f"{'entry age (s)':<14} {'rule':<8} {'objects':<8} {'pairs':>6} {'GT speed':>9} "
          f"{'observed':>9} {'obs. error':>10} {'predicted':>10}   (medians, m/s)")
    for window in WINDOWS:
        for rule in ("nearest", "longest"):
            r = collect(model, ds, args.scenes, args.stride, args.frames, window,
                        rule == "longest")
            for name, m in (("moving", r[:, 0] > 1.0), ("static", r[:, 0] <= 0.5)):
                if not m.any():
                    continue
                med = np.median(r[m], axis=0)
                print(f"{window[0]:.2f}-{window[1]:.2f}      {rule:<8} {name:<8} "
                      f"{int(m.sum()):>6} {med[0]:>9.2f} {med[1]:>9.2f} {med[2]:>10.2f} "
                      f"{med[3]:>10.2f}")


if __name__ == "__main__":
    main()
