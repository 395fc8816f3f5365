"""Mean ± std over seeds of each temporal variant's offline metrics, and whether the
differences between variants exceed the seed-to-seed spread.

Reads `<runs>/<prefix>_<variant>_s<seed>/eval_s101.json` (written by
deploy/train/ablation4.sh) for one interval spec.

    .venv/bin/python bench/ablation_summary.py [--runs runs] [--prefix ablation4]
        [--interval profile:orin] [--markdown]
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

VARIANTS = ("none", "mln", "ode")
METRICS = ("mAP", "NDS", "mATE", "mAVE", "minADE")


def load(runs: Path, prefix: str, interval: str) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {v: [] for v in VARIANTS}
    pattern = re.compile(rf"{re.escape(prefix)}_({'|'.join(VARIANTS)})_s(\d+)$")
    for d in sorted(runs.iterdir()):
        m = pattern.match(d.name)
        f = d / "eval_s101.json"
        if m and f.is_file():
            entry = json.loads(f.read_text())["intervals"].get(interval)
            if entry is not None:
                out[m.group(1)].append(entry | {"seed": int(m.group(2))})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="runs")
    ap.add_argument("--prefix", default="ablation4")
    ap.add_argument("--interval", default="profile:orin")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    results = load(Path(args.runs), args.prefix, args.interval)
    if not any(results.values()):
        raise SystemExit(f"no {args.prefix}_<variant>_s<seed>/eval_s101.json under {args.runs}")
    stats: dict[str, dict[str, tuple[float, float]]] = {}
    for v, entries in results.items():
        if entries:
            stats[v] = {k: (float(np.mean([e[k] for e in entries])),
                            float(np.std([e[k] for e in entries], ddof=1)) if len(entries) > 1
                            else float("nan")) for k in METRICS}
    sep = " | " if args.markdown else "  "
    head = ["temporal", "seeds", *METRICS]
    print(("| " + sep.join(head) + " |") if args.markdown else sep.join(f"{h:>15}" for h in head))
    if args.markdown:
        print("|" + "---|" * len(head))
    for v, s in stats.items():
        cells = [v, str(len(results[v]))] + [f"{m:.3f} ± {sd:.3f}" for m, sd in s.values()]
        print(("| " + sep.join(cells) + " |") if args.markdown
              else sep.join(f"{c:>15}" for c in cells))
    for k in ("mAP", "NDS"):
        present = [v for v in VARIANTS if v in stats]
        order = sorted(present, key=lambda v: -stats[v][k][0])
        means = [stats[v][k][0] for v in present]
        spread = max(stats[v][k][1] for v in present)
        gap = max(means) - min(means)
        verdict = ("exceeds" if np.isfinite(spread) and gap > 2 * spread
                   else "does not exceed")
        print(f"{k}: order {' > '.join(order)}; largest gap {gap:.3f} {verdict} twice the "
              f"largest seed std ({spread:.3f})")


if __name__ == "__main__":
    main()
