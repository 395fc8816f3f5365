"""Do LASP's trajectories know more about motion than a tracker? Replayed on its tracks.

The trajectory compensator moves each box of the latest result on its own; the Kalman
tracker first tracks (smoothed positions, coasting through misses, certainty-ranked
scores) and then moves its tracks by a coordinated-turn model. Comparing the two rows
of a run mixes tracking with motion. This replays a run's detections (in arrival order,
as `tune_kalman.py` does) through the same tracker with the motion from the data time
to the query time taken from different sources, everything else equal:

- `tracker`: the tracker's own answer (its coordinated-turn motion);
- `chosen`: each moving track (motion test) follows the most probable mode of its
  latest matched detection, from the tracks' data time to the query time;
- `nearest`: the same with the mode whose position at `--horizon` s is nearest where
  the track's own velocity puts it (the modes' shapes, the tracker's observed motion);
- and, for reference, the per-box compensators `zero-hold` and `trajectory` (the run's
  rows, replayed).

If `chosen` or `nearest` beat `tracker`, the head predicts motion the tracker cannot see;
if not, the trajectories carry nothing beyond the tracker's own estimate.

    .venv/bin/python bench/trajectory_on_tracks.py --log runs/<run>/run.log \\
        [--log runs/<other>/run.log ...] [--data DIR] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from lasp.shared.boxes import Boxes
from lasp.shared.compensation.base import Compensator
from lasp.shared.compensation.kalman import KalmanCompensator, _Tracks
from lasp.shared.compensation.registry import make_compensator
from lasp.shared.data.errors import DatasetError
from lasp.shared.scoring.detection import detection_metrics
from lasp.shared.scoring.runlog import RunLogError

sys.path.insert(0, str(Path(__file__).resolve().parent))
from compensation_errors import mode_positions
from tune_kalman import load_run, replay

MOTIONS = ("tracker", "chosen", "nearest")
REFERENCES = ("zero-hold", "trajectory")


class TrajectoryOnTracks(KalmanCompensator):
    """The Kalman tracker whose moving tracks follow a mode of their latest matched
    detection (`motion`: "chosen" or "nearest") instead of its own motion model.

    Only the centres change (what mAP matches on); velocity, yaw and scores stay the
    tracker's, and standing tracks (motion test) or tracks whose detection had no finite
    trajectory answer as the tracker does."""

    def __init__(self, motion: str = "chosen", horizon_s: float = 0.5, **options) -> None:
        if motion not in ("chosen", "nearest") or horizon_s <= 0:
            raise ValueError("motion must be 'chosen' or 'nearest', horizon_s > 0")
        self.motion, self.horizon_s = motion, float(horizon_s)
        super().__init__(**options)

    def reset(self) -> None:
        super().reset()
        self._clear((0, 0, 2))

    def _clear(self, shape: tuple[int, ...]) -> None:
        """An empty store for trajectories of `shape` (M, S, 2)."""
        self._ids = np.zeros(0, np.int64)  # sorted ids of live tracks with a trajectory
        self._offsets = np.zeros((0, *shape))  # waypoints relative to the detected centre
        self._prob = np.zeros((0, shape[0]))
        self._hit_us = np.zeros(0, np.int64)  # data time of each one's detection
        self._times = np.zeros(0)  # the waypoints' times after that data time

    def _along(self, offsets: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """(n, M, 2) displacement of every mode of `offsets` (n, M, S, 2) tau (n,) s
        after its detection, interpolated as the trajectory compensator does."""
        return mode_positions(np.zeros((len(offsets), 2)), offsets, self._times, tau)

    def update(self, boxes: Boxes, t0_us: int) -> None:
        super().update(boxes, t0_us)
        live = np.isin(self._ids, self._tracks.track_id)
        self._ids, self._offsets = self._ids[live], self._offsets[live]
        self._prob, self._hit_us = self._prob[live], self._hit_us[live]

    def _remember(self, ids: np.ndarray, det: Boxes, t0_us: int) -> None:
        """Store (replace) the trajectories of the tracks `ids` just matched or born."""
        if det.traj is None or len(det) == 0:
            return
        offsets = det.traj - det.center[:, None, None, :2]
        if self._offsets.shape[1:] != offsets.shape[1:]:  # the first, or a new model
            self._clear(offsets.shape[1:])
        self._times = np.asarray(det.traj_times, np.float64)
        ok = np.isfinite(offsets).all(axis=(1, 2, 3)) & np.isfinite(det.traj_prob).all(1)
        keep = ~np.isin(self._ids, ids)
        ids_all = np.concatenate([self._ids[keep], ids[ok]])
        order = np.argsort(ids_all)

        def merged(old: np.ndarray, new: np.ndarray) -> np.ndarray:
            return np.concatenate([old[keep], new[ok]])[order]

        self._offsets = merged(self._offsets, offsets)
        self._prob = merged(self._prob, det.traj_prob)
        self._hit_us = merged(self._hit_us, np.full(len(det), t0_us, np.int64))
        self._ids = ids_all[order]

    def _correct(self, tr: _Tracks, ti: np.ndarray, det: Boxes, t0_us: int) -> None:
        super()._correct(tr, ti, det, t0_us)
        self._remember(tr.track_id[ti], det, t0_us)

    def _birth(self, det: Boxes, t0_us: int) -> _Tracks:
        born = super()._birth(det, t0_us)
        self._remember(born.track_id, det, t0_us)
        return born

    def predict(self, t_query_us: int) -> Boxes:
        answer = super().predict(t_query_us)
        out = self._out
        if len(answer) == 0 or len(self._ids) == 0:
            return answer
        pos = np.minimum(np.searchsorted(self._ids, out.track_id), len(self._ids) - 1)
        follow = (self._ids[pos] == out.track_id) & (out.p_moving >= 0.5)
        if not follow.any():
            return answer
        rows, j = np.flatnonzero(follow), pos[follow]
        offsets = self._offsets[j]
        if self.motion == "chosen":
            mode = np.argmax(self._prob[j], axis=1)
        else:
            at_h = self._along(offsets, np.full(len(j), self.horizon_s))
            want = out.state[rows, 2:4] * self.horizon_s
            mode = np.argmin(((at_h - want[:, None]) ** 2).sum(-1), 1)
        path = offsets[np.arange(len(j)), mode][:, None]  # (n, 1, S, 2)
        hit = self._hit_us[j]
        move = (self._along(path, (int(t_query_us) - hit) / 1e6)
                - self._along(path, (self._t_us - hit) / 1e6))[:, 0]
        centre = answer.center.copy()
        centre[rows, :2] = out.state[rows, :2] + move
        return replace(answer, center=centre)


def factory_for(name: str, horizon_s: float) -> Callable[[dict], Compensator]:
    """A compensator maker for `replay` by row name."""
    if name == "tracker":
        return lambda _setting: KalmanCompensator()
    if name in ("chosen", "nearest"):
        return lambda _setting: TrajectoryOnTracks(name, horizon_s)
    return lambda _setting: make_compensator(name)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--log", action="append", required=True, help="a run's run.log (repeatable)")
    p.add_argument("--data", default=None, help="the world (default: the run's dataroot)")
    p.add_argument("--horizon", type=float, default=0.5,
                   help="seconds at which `nearest` compares each mode with the track's velocity")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    names = REFERENCES + MOTIONS
    rows = []
    for log in args.log:
        try:
            run, gt, grace_us, config = load_run(log, args.data)
        except (RunLogError, DatasetError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        got = {}
        for name in names:
            keys, answers = replay(run, {}, grace_us, factory=factory_for(name, args.horizon))
            got[name] = detection_metrics(gt, keys, answers, config).get("mAP")
        if any(v is None for v in got.values()):
            print(f"error: {log}: no mAP (no scored ground truth)", file=sys.stderr)
            return 1
        rows.append({"log": log, "mAP": got})
        print(f"{log}: done ({len(rows)} of {len(args.log)})", file=sys.stderr, flush=True)
    print("| run | " + " | ".join(names) + " | chosen - tracker | nearest - tracker |")
    print("|---|" + "---|" * (len(names) + 2))
    for row in rows:
        got = row["mAP"]
        gains = [got[m] - got["tracker"] for m in ("chosen", "nearest")]
        print(f"| {Path(row['log']).parent.name} | " + " | ".join(f"{got[n]:.4f}" for n in names)
              + " | " + " | ".join(f"{g:+.4f}" for g in gains) + " |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
