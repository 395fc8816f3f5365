"""What a checkpoint's memory is worth offline: with memory against every frame alone, over
interval seeds, plus each query group masked and the per-group / per-speed diagnostics.

    python bench/memory_worth.py --data data/eval_s101 --checkpoint deploy/models/lasp_small.pt \\
        --tag stage10 --out runs/memory_worth [--seeds 0 1 2] [--interval orin] [--threads 1]

Each evaluation is one `lasp eval` run (its JSON in OUT/TAG_*.json, reused when present,
so an interrupted measurement continues); the table (markdown) goes to stdout and
OUT/TAG.md. The memory's worth is mAP with memory minus mAP with `--no-memory`, per seed
(the Δ of a "with memory" row); a masked group's Δ is against the run with memory.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ABLATIONS = ("proposals", "propagated", "temporal-keys")


def run_eval(args: argparse.Namespace, name: str, *extra: str) -> dict:
    """One `lasp eval` (skipped when its JSON exists); its report."""
    out = Path(args.out) / f"{args.tag}_{name}.json"
    if not out.is_file():
        cmd = [sys.executable, "-m", "lasp.cli", "eval", "--data", args.data, "--split", "all",
               "--checkpoint", args.checkpoint, "--interval-ms", args.interval,
               "--threads", str(args.threads), "--json", str(out), *extra]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"memory_worth: {' '.join(cmd)} failed:\n{r.stderr.strip()}")
    return json.loads(out.read_text())


def metrics(report: dict) -> dict:
    (entry,) = report["intervals"].values()
    if "error" in entry:
        sys.exit(f"memory_worth: {entry['error']}")
    return entry


def table(rows: list[tuple[str, dict, dict | None]]) -> list[str]:
    cols = ("mAP", "NDS", "mATE", "mAVE")
    lines = ["| run | " + " | ".join(cols) + " | Δ mAP | Δ mAVE |",
             "|---" * (len(cols) + 3) + "|"]
    for name, e, ref in rows:
        worth = "" if ref is None else f"{e['mAP'] - ref['mAP']:+.3f}"
        dave = "" if ref is None else f"{e['mAVE'] - ref['mAVE']:+.3f}"
        lines.append(f"| {name} | " + " | ".join(f"{e[c]:.3f}" for c in cols)
                     + f" | {worth} | {dave} |")
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--tag", required=True, help="names the JSON files and the table")
    ap.add_argument("--out", default="runs/memory_worth")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--interval", default="orin", help="one lasp eval --interval-ms spec")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    Path(args.out).mkdir(parents=True, exist_ok=True)
    rows: list[tuple[str, dict, dict | None]] = []
    worth = []
    for s in args.seeds:
        with_m = metrics(run_eval(args, f"orin_s{s}", "--seed", str(s)))
        alone = metrics(run_eval(args, f"nomem_s{s}", "--seed", str(s), "--no-memory"))
        rows += [(f"seed {s}, with memory", with_m, alone), (f"seed {s}, every frame alone",
                                                             alone, None)]
        worth.append(with_m["mAP"] - alone["mAP"])
    s0 = args.seeds[0]
    base = metrics(run_eval(args, f"orin_s{s0}", "--seed", str(s0)))
    for a in ABLATIONS:
        e = metrics(run_eval(args, f"ablate_{a}_s{s0}", "--seed", str(s0), "--ablate", a))
        rows.append((f"seed {s0}, {a} masked (change vs with memory)", e, base))
    diag = run_eval(args, f"diagnose_s{s0}", "--seed", str(s0), "--diagnose")
    from lasp.shared.training.diagnostics import format_diagnostics

    lines = [f"## {args.tag}: {args.checkpoint} on {args.data}, intervals {args.interval}", "",
             *table(rows), "",
             f"memory worth over seeds {args.seeds}: "
             + ", ".join(f"{w:+.3f}" for w in worth)
             + f" (mean {sum(worth) / len(worth):+.3f})", "", "```",
             *[format_diagnostics(d) for d in diag["diagnostics"].values()], "```"]
    text = "\n".join(lines)
    (Path(args.out) / f"{args.tag}.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
