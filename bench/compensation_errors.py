"""Why a compensator wins or loses: displacement errors per speed bin and per horizon.

From a run's durable log (`runs/<run>/run.log`, any `lasp bench` run with the LASP
detector), every query is answered as the scorer does: the latest detection that had
reached it by the query's deadline. Each of its boxes (score >= the floor) is matched
to the ground truth at its own data time t0 (same class, BEV centre within 2 m, greedy
by score), so it has an object, and that object a position at the query time t_q. Then,
for the same boxes, the centre error at t_q of:

- zero-hold (the box where it was), constant velocity (box + v tau), the trajectory's
  chosen mode (what `trajectory` answers) and its best mode (the one nearest the truth);
- the Kalman tracker's own streamed answer, matched to the same object at t_q;
- the headroom oracle (the box moved by its object's true motion: its error at t0).

Binned by GT speed (0-1, 1-3, 3-8, > 8 m/s) and by horizon tau = t_q - t0. It also
shows why mATE can fall while mAP does not: mAP counts a box only when it crosses a
match threshold (0.5 / 1 / 2 / 4 m), so it lists, per threshold, the pairs the trajectory
brought inside (gained) and took outside (lost) against zero-hold, and how often the
chosen mode is the best one.

    .venv/bin/python bench/compensation_errors.py --log runs/<run>/run.log \\
        [--data data/synth] [--json out.json] [--plot out.png]
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np

from lasp.shared.boxes import Boxes
from lasp.shared.compensation.oracle import index_in, match_to_truth
from lasp.shared.compensation.trajectory import TrajectoryCompensator
from lasp.shared.data.errors import DatasetError
from lasp.shared.data.reader import Dataset
from lasp.shared.scoring.deadlines import (
    deadlines_of,
    latest_detections,
    queries_of,
    select_outputs,
)
from lasp.shared.scoring.records import parse_records
from lasp.shared.scoring.runlog import RunLogError, iter_log

SPEED_BINS = (0.0, 1.0, 3.0, 8.0, np.inf)
HORIZON_BINS = (0.0, 0.3, 0.6, 0.9, 1.2, 1.5, np.inf)
THRESHOLDS_M = (0.5, 1.0, 2.0, 4.0)
METHODS = ("zero-hold", "constant-velocity", "kalman", "trajectory", "best mode", "oracle")
SCORE_FLOOR = 0.3
MATCH_M = 2.0


def mode_positions(centre_xy: np.ndarray, traj: np.ndarray, times: np.ndarray,
                   tau: float | np.ndarray) -> np.ndarray:
    """(N, M, 2) every mode's position at tau (one for all boxes, or (N,) one each):
    linear between the waypoints with the box centre at 0, the last segment
    extrapolated (as the trajectory compensator does)."""
    t = np.concatenate([[0.0], times])
    pts = np.concatenate([np.broadcast_to(centre_xy[:, None, None], (*traj.shape[:2], 1, 2)),
                          traj], axis=2)  # (N, M, S+1, 2)
    tau = np.broadcast_to(np.asarray(tau, np.float64), (len(traj),))
    k = np.clip(np.searchsorted(t, tau, side="right") - 1, 0, len(t) - 2)
    u = ((tau - t[k]) / (t[k + 1] - t[k]))[:, None, None]
    rows = np.arange(len(traj))
    return pts[rows, :, k] + u * (pts[rows, :, k + 1] - pts[rows, :, k])


def _gt(ds: Dataset, scene: str, t: int) -> tuple[Boxes, np.ndarray] | None:
    try:
        gt = ds.ground_truth(ds.frame_at(scene, t))
    except DatasetError:
        return None
    return gt.boxes, np.asarray(gt.instance, np.int64)


def collect(log: Path, ds: Dataset, grace_ms: float) -> dict[str, np.ndarray]:
    """One row per (query, matched detected box): speed, horizon and every method's error."""
    run = parse_records(iter_log(log))
    deadlines = deadlines_of(run)
    queries = queries_of(run)
    grace_us = grace_ms * 1e3
    # the latest detection by data time that had arrived by each deadline (the oracle's rule)
    chosen = latest_detections(queries, run.detections, deadlines.offset_us, grace_us)
    kalman = select_outputs(queries, run.streams.get("kalman", []), deadlines.offset_us,
                            grace_us)
    rows: dict[str, list] = {k: [] for k in ("speed", "tau", "chosen_is_best", "moved_m",
                                              "true_move_m", *METHODS)}
    traj_comp = TrajectoryCompensator()
    for q, d, (kal, _) in zip(queries, chosen, kalman, strict=True):
        if d is None:
            continue
        boxes = d.boxes.select(d.boxes.score >= SCORE_FLOOR)
        g0, gq = _gt(ds, d.scene, d.t0), _gt(ds, q.scene, q.t)
        if g0 is None or gq is None or len(boxes) == 0:
            continue
        pi, gi = match_to_truth(boxes, g0[0], MATCH_M)
        qi = index_in(gq[1], g0[1][gi])
        keep = qi >= 0
        pi, gi, qi = pi[keep], gi[keep], qi[keep]
        if len(pi) == 0:
            continue
        tau = (q.t - d.t0) / 1e6
        truth = gq[0].center[qi, :2]
        xy = boxes.center[pi, :2]
        err = {
            "zero-hold": np.linalg.norm(xy - truth, axis=1),
            "constant-velocity": np.linalg.norm(xy + boxes.velocity[pi] * tau - truth, axis=1),
            "oracle": np.linalg.norm(xy - g0[0].center[gi, :2], axis=1),
        }
        if boxes.traj is not None:
            traj_comp.reset()
            traj_comp.update(boxes, d.t0)
            answer = traj_comp.predict(q.t).center[pi, :2]
            err["trajectory"] = np.linalg.norm(answer - truth, axis=1)
            modes = mode_positions(xy, boxes.traj[pi], np.asarray(boxes.traj_times), tau)
            mode_err = np.linalg.norm(modes - truth[:, None], axis=-1)
            err["best mode"] = mode_err.min(axis=1)
            best = mode_err.argmin(axis=1)
            picked = np.argmax(np.where(np.isfinite(boxes.traj_prob[pi]), boxes.traj_prob[pi],
                                        -np.inf), axis=1)
            rows["chosen_is_best"].append(best == picked)
            rows["moved_m"].append(np.linalg.norm(answer - xy, axis=1))
        else:
            for k in ("trajectory", "best mode"):
                err[k] = np.full(len(pi), np.nan)
            rows["chosen_is_best"].append(np.zeros(len(pi), bool))
            rows["moved_m"].append(np.full(len(pi), np.nan))
        err["kalman"] = _kalman_errors(kal.boxes if kal is not None else None, gq, qi)
        rows["true_move_m"].append(np.linalg.norm(truth - g0[0].center[gi, :2], axis=1))
        rows["speed"].append(np.hypot(*g0[0].velocity[gi].T))
        rows["tau"].append(np.full(len(pi), tau))
        for k in METHODS:
            rows[k].append(err[k])
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in rows.items()}


def _kalman_errors(kal: Boxes | None, gq: tuple[Boxes, np.ndarray], qi: np.ndarray
                   ) -> np.ndarray:
    """The tracker's error on each object (GT index qi at t_q), NaN where no track of its
    class was within MATCH_M."""
    out = np.full(len(qi), np.nan)
    if kal is None or len(kal) == 0:
        return out
    kal = kal.select(kal.score >= SCORE_FLOOR)
    ki, gi = match_to_truth(kal, gq[0], MATCH_M)
    where = index_in(gi, qi)
    hit = where >= 0
    out[hit] = np.linalg.norm(kal.center[ki[where[hit]], :2] - gq[0].center[qi[hit], :2],
                              axis=1)
    return out


def _label(lo: float, hi: float, unit: str) -> str:
    return f"> {lo:g} {unit}" if not np.isfinite(hi) else f"{lo:g}-{hi:g} {unit}"


def summarise(rows: dict[str, np.ndarray]) -> dict:
    """Median errors per bin and method, the threshold crossings and the mode choice."""
    out: dict = {"pairs": len(rows["tau"]), "by_speed": {}, "by_horizon": {}}
    for axis, key, bins, unit in (("by_speed", "speed", SPEED_BINS, "m/s"),
                                  ("by_horizon", "tau", HORIZON_BINS, "s")):
        for lo, hi in itertools.pairwise(bins):
            sel = (rows[key] >= lo) & (rows[key] < hi)
            cell = {"pairs": int(sel.sum())}
            for m in METHODS:
                e = rows[m][sel]
                e = e[np.isfinite(e)]
                cell[m] = float(np.median(e)) if len(e) else None
            cell["true_move_m"] = float(np.median(rows["true_move_m"][sel])) if sel.any() else None
            out[axis][_label(lo, hi, unit)] = cell
    zh, tr = rows["zero-hold"], rows["trajectory"]
    ok = np.isfinite(tr)
    out["crossings"] = {f"{th:g} m": {"gained": int(((zh > th) & (tr <= th) & ok).sum()),
                                      "lost": int(((zh <= th) & (tr > th) & ok).sum())}
                        for th in THRESHOLDS_M}
    moving = rows["speed"] > 1.0
    out["chosen_is_best"] = float(rows["chosen_is_best"].mean()) if len(ok) else None
    out["moved"] = {
        "trajectory_moves_moving_m": _med(rows["moved_m"][moving]),
        "true_moves_moving_m": _med(rows["true_move_m"][moving]),
        "trajectory_moves_static_m": _med(rows["moved_m"][~moving]),
        "share_moving": float(moving.mean()) if len(moving) else None,
    }
    return out


def _med(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) else None


def markdown(s: dict) -> str:
    def cell(x: float | None) -> str:
        return "—" if x is None else f"{x:.2f}"

    lines = [f"{s['pairs']} (query, detected box) pairs matched to an object at t0 and t_q; "
             "median centre error at the query time (m)", ""]
    for axis, title in (("by_speed", "GT speed"), ("by_horizon", "horizon tau")):
        lines += [f"| {title} | pairs | true move | " + " | ".join(METHODS) + " |",
                  "|" + "---|" * (3 + len(METHODS))]
        for label, c in s[axis].items():
            lines.append(f"| {label} | {c['pairs']} | {cell(c['true_move_m'])} | "
                         + " | ".join(cell(c[m]) for m in METHODS) + " |")
        lines.append("")
    lines += ["| threshold | pairs brought inside by trajectory | taken outside |", "|---|---|---|"]
    lines += [f"| {k} | {v['gained']} | {v['lost']} |" for k, v in s["crossings"].items()]
    mv = s["moved"]
    lines += ["", f"chosen mode = best mode for {100 * (s['chosen_is_best'] or 0):.0f} % of "
              f"pairs; objects faster than 1 m/s ({100 * (mv['share_moving'] or 0):.0f} % of "
              f"pairs) moved by the trajectory a median {cell(mv['trajectory_moves_moving_m'])} m "
              f"against a true {cell(mv['true_moves_moving_m'])} m; standing ones "
              f"{cell(mv['trajectory_moves_static_m'])} m."]
    return "\n".join(lines)


def plot(s: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, axis, xlabel in ((axes[0], "by_speed", "GT speed bin"),
                             (axes[1], "by_horizon", "horizon tau = t_q - t0")):
        labels = list(s[axis])
        for i, m in enumerate(METHODS):
            ax.plot(labels, [s[axis][b][m] if s[axis][b][m] is not None else np.nan
                             for b in labels], marker="osD^vx"[i], label=m)
        ax.plot(labels, [s[axis][b]["true_move_m"] or np.nan for b in labels], "k:",
                label="true displacement")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("median centre error at t_q (m)")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--log", required=True, help="run.log of a lasp bench run")
    p.add_argument("--data", default=None, help="dataroot (default: the log's)")
    p.add_argument("--grace-ms", type=float, default=None, help="default: the run's")
    p.add_argument("--json", default=None, help="write the summary here")
    p.add_argument("--plot", default=None, help="write the error plot here (PNG)")
    args = p.parse_args(argv)
    try:
        from lasp.shared.scoring.runlog import meta_of

        meta = meta_of(iter_log(args.log))
        ds = Dataset(args.data or meta["dataroot"])
    except (RunLogError, DatasetError, KeyError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    grace = args.grace_ms if args.grace_ms is not None else float(meta.get("grace_ms", 50.0))
    rows = collect(Path(args.log), ds, grace)
    if not len(rows["tau"]):
        print("error: no detected box matched an object at both times", file=sys.stderr)
        return 1
    s = summarise(rows)
    print(markdown(s))
    if args.json:
        Path(args.json).write_text(json.dumps(s, indent=1))
    if args.plot:
        plot(s, Path(args.plot))
    return 0


if __name__ == "__main__":
    sys.exit(main())
