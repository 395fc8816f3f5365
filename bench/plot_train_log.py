"""Loss curves of training runs, from their `train_log.jsonl`, one panel per loss part.

    .venv/bin/python bench/plot_train_log.py --run runs/lasp_stage5:"stage 5" \
        --run runs/lasp_stage6:"stage 6" --out docs/train_loss_stage5_6.png [--window 100]

Each curve is a moving mean over --window steps (single steps are too noisy to
read: a clip of three frames of one scene). Steps with a skipped (non-finite)
update are left out. Prints the mean of each part over the first and the last
window of every run, so a figure comes with its numbers.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

PARTS = ("loss", "cls", "box", "traj", "dense")


def read_log(run: Path) -> dict[str, np.ndarray]:
    path = run / "train_log.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path}: no training log")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            raise SystemExit(f"{path}:{n}: not a JSON line") from None
    rows = [r for r in rows if not r.get("skipped")]
    out = {"step": np.array([r["step"] for r in rows])}
    for part in PARTS:
        out[part] = np.array([r.get(part, np.nan) for r in rows], float)
    return out


def moving_mean(x: np.ndarray, w: int) -> np.ndarray:
    if len(x) < w:
        return np.full(len(x), np.nanmean(x) if len(x) else np.nan)
    c = np.cumsum(np.insert(np.nan_to_num(x), 0, 0.0))
    m = (c[w:] - c[:-w]) / w
    return np.concatenate([np.full(w - 1, np.nan), m])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", action="append", required=True, metavar="DIR[:LABEL]")
    p.add_argument("--out", required=True)
    p.add_argument("--window", type=int, default=100)
    args = p.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PARTS), figsize=(4 * len(PARTS), 3.2))
    for spec in args.run:
        folder, _, label = spec.partition(":")
        log = read_log(Path(folder))
        label = label or Path(folder).name
        w = args.window
        for ax, part in zip(axes, PARTS, strict=True):
            ax.plot(log["step"], moving_mean(log[part], w), label=label, lw=1.2)
            ax.set_title(part)
            ax.set_xlabel("step")
        first = {k: float(np.nanmean(log[k][:w])) for k in PARTS}
        last = {k: float(np.nanmean(log[k][-w:])) for k in PARTS}
        print(f"{label}: {len(log['step'])} steps; first / last {w}: "
              + ", ".join(f"{k} {first[k]:.3f} / {last[k]:.3f}" for k in PARTS))
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
