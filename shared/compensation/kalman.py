"""Tracking-by-detection compensator: per-class gated Hungarian association
and a coordinated-turn EKF per track, predicted to the query time.

All association and filtering happens in `update` (when a detection result
arrives); `predict` only advances the held track means by t_q − t_last, one
vectorised closed-form step for all tracks. With `hold` it does not: the same
tracks are answered as they stood at the latest result's data time (the
`kalman-held` method), which tells the tracker's fusion from its compensation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..boxes import Boxes
from ..classes import DETECTION_CLASSES
from . import ct_model as ct
from . import motion_test as mt
from .association import associate
from .base import US_PER_S, InOrder
from .kalman_params import ClassParams, class_table


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles into [-pi, pi), leaving those already there bit-for-bit alone."""
    return np.where(np.abs(a) > np.pi, (a + np.pi) % (2 * np.pi) - np.pi, a)


@dataclass
class _Tracks:
    """Struct of arrays, one row per live track."""

    state: np.ndarray  # (T, 6) x, y, vx, vy, yaw, omega
    cov: np.ndarray  # (T, 6, 6)
    label: np.ndarray  # (T,) int64
    z: np.ndarray  # (T,) smoothed centre height
    size: np.ndarray  # (T, 3) smoothed w, l, h
    attribute: np.ndarray  # (T,) of the latest matched detection
    score: np.ndarray  # (T,) of the latest matched detection
    hits: np.ndarray  # (T,) matched detections so far
    misses: np.ndarray  # (T,) consecutive results without a match
    last_hit_us: np.ndarray  # (T,) data time of the latest match
    track_id: np.ndarray  # (T,) int64, unique within a scene
    still_xy: np.ndarray  # (T, 2) position under the standing hypothesis
    still_cov: np.ndarray  # (T, 2, 2)
    p_moving: np.ndarray  # (T,) probability that the track moves

    @classmethod
    def empty(cls) -> _Tracks:
        f, i = np.zeros(0), np.zeros(0, np.int64)
        return cls(np.zeros((0, 6)), np.zeros((0, 6, 6)), i, f, np.zeros((0, 3)), i, f, i, i, i,
                   i, np.zeros((0, 2)), np.zeros((0, 2, 2)), f)

    def take(self, index: np.ndarray) -> _Tracks:
        return _Tracks(**{k: v[index] for k, v in vars(self).items()})

    def concat(self, other: _Tracks) -> _Tracks:
        return _Tracks(**{k: np.concatenate([v, getattr(other, k)]) for k, v in vars(self).items()})

    def __len__(self) -> int:
        return len(self.label)


class KalmanCompensator(InOrder):
    """Kalman tracker over the detection stream; answers with the tracks at t_q.

    Life cycle: every unmatched detection starts a *tentative* track; it is
    *confirmed* after `min_hits` matches. A tentative track is dropped at its
    first miss; a confirmed one when it has not been matched for more than
    `max_age_s` seconds of data time and more than `min_misses` results in a row
    (intervals may be irregular: ages and
    process noise are in seconds, not frames).

    Output at `predict(t_q)`:
    - every track matched in the latest result (tentative ones too when
      `output_tentative`, so a new object is reported at once, as the detector
      itself would), with that detection's score;
    - confirmed tracks missed in the latest result but alive (*coasting*),
      when `output_coasting`, with score × `coast_score_factor` ** misses, so
      they rank below fresh detections;
    - scores are further × 1 / (1 + var / `position_var_m2`), var the trace of
      the answer's predicted BEV position covariance at t_q (the standing
      filter's for a standing track): mAP ranks boxes by score and counts one only
      within 0.5-4 m of its object, so an answer whose place is less certain (a
      new track, a mover a second ahead) should rank below a settled one. None
      turns it off;
    - scores are further × exp(−(t_q − last match) / `score_decay_s`) when
      that is set (off by default: the age of the whole result is the same for
      every box, and ranking across frames is the scorer's business).
    Position, velocity and yaw are the track's mean advanced to t_q by the
    coordinated-turn model, unless `motion_test` finds the track more likely
    standing than moving (`motion_test.py`): then it answers from its standing
    position with zero velocity, so noise in a parked car's velocity does not
    carry its box off over a long latency; z and size are running means of the matched
    detections (exponential with weight `smoothing` after the first
    1/`smoothing` hits); class never changes; attribute is the latest
    matched one. `extra["track_id"]` gives the track ids row by row.
    Trajectories are not carried (tracks have none).

    `hold` answers every query as if it were asked at the tracks' own data time (the
    latest result's): the same tracks, scores and certainty ranking, no motion to t_q.
    Tracking (association, smoothing, coasting through misses, which moves a missed
    track up to that data time) is all there; compensation is not. It is the method
    `kalman-held` (`held_name`): kalman (held) minus zero-hold is what fusing frames
    wins, kalman minus kalman (held) what moving the tracks to t_q wins.
    """

    name = "kalman"
    held_name = "kalman-held"  # the method of the same tracker with `hold`

    def __init__(
        self,
        min_hits: int = 2,
        max_age_s: float = 1.0,
        min_misses: int = 2,
        output_tentative: bool = True,
        output_coasting: bool = True,
        coast_score_factor: float = 0.5,
        score_decay_s: float | None = None,
        smoothing: float = 0.3,
        init_yaw_rate_std_radps: float = 0.5,
        class_params: dict[str, dict | ClassParams] | None = None,
        motion_test: bool = True,
        still_vel_std_mps: float = 0.2,
        still_drift_std_mps: float = 0.1,
        moving_prior: float = 0.3,
        moving_speed_std_mps: float = 4.0,
        switch_prob: float = 0.05,
        position_var_m2: float | None = 8.0,
        hold: bool = False,
    ) -> None:
        if min_hits < 1 or max_age_s < 0 or min_misses < 0 or not 0 < smoothing <= 1:
            raise ValueError("need min_hits >= 1, max_age_s >= 0, min_misses >= 0, "
                             "0 < smoothing <= 1")
        if not 0 <= coast_score_factor <= 1 or (score_decay_s is not None and score_decay_s <= 0):
            raise ValueError("need 0 <= coast_score_factor <= 1 and score_decay_s > 0 or None")
        self.min_hits = int(min_hits)
        self.max_age_us = round(max_age_s * US_PER_S)
        # at low rates max_age_s alone is one result or less (1 Hz: the first miss kills
        # every track); a confirmed track outlives this many consecutive misses regardless
        self.min_misses = int(min_misses)
        self.output_tentative = output_tentative
        self.output_coasting = output_coasting
        self.coast_score_factor = float(coast_score_factor)
        self.score_decay_s = score_decay_s
        self.smoothing = float(smoothing)
        self.init_yaw_rate_std = float(init_yaw_rate_std_radps)
        if min(still_vel_std_mps, moving_speed_std_mps) <= 0 or still_drift_std_mps < 0:
            raise ValueError("need still_vel_std_mps > 0, moving_speed_std_mps > 0 and "
                             "still_drift_std_mps >= 0")
        if not 0 < moving_prior < 1 or not 0 <= switch_prob < 1:
            raise ValueError("need 0 < moving_prior < 1 and 0 <= switch_prob < 1")
        self.motion_test = bool(motion_test)
        self.still_vel_var = float(still_vel_std_mps) ** 2
        self.still_drift_var = float(still_drift_std_mps) ** 2  # m^2 per second
        self.moving_prior = float(moving_prior)
        self.moving_speed_std = float(moving_speed_std_mps)
        self.switch_prob = float(switch_prob)
        if position_var_m2 is not None and position_var_m2 <= 0:
            raise ValueError("need position_var_m2 > 0 or None")
        self.position_var = position_var_m2
        self.hold = bool(hold)
        if self.hold:
            self.name = self.held_name
        self._p = class_table(class_params)
        self.stale_updates = 0
        self.reset()

    # -- contract -----------------------------------------------------------

    def reset(self) -> None:
        self._tracks = _Tracks.empty()
        self._t_us: int | None = None  # data time the track states refer to
        self._next_id = 0
        self._out = _Tracks.empty()
        self._out_score = np.zeros(0)
        self._var_terms = np.zeros((3, 0))

    @property
    def data_time_us(self) -> int | None:
        return self._t_us

    @property
    def num_tracks(self) -> int:
        return len(self._tracks)

    def update(self, boxes: Boxes, t0_us: int) -> None:
        """Propagate every track to t0, associate per class, correct, manage
        births and deaths. A result older than the tracks' time is not taken
        (an out-of-sequence measurement; counted in `stale_updates`)."""
        t0_us = int(t0_us)
        if self._stale(t0_us):
            return
        label = np.asarray(boxes.label, np.int64)
        if np.any((label < 0) | (label >= len(DETECTION_CLASSES))):
            raise ValueError("Boxes.label outside DETECTION_CLASSES")
        tr = self._tracks
        if len(tr) and self._t_us is not None:
            dt = np.full(len(tr), (t0_us - self._t_us) / US_PER_S)
            lab = tr.label
            tr.state, tr.cov = ct.propagate(
                tr.state, tr.cov, dt, self._p["accel_std_mps2"][lab],
                self._p["yaw_accel_std_radps2"][lab],
            )
            tr.still_cov = tr.still_cov + (self.still_drift_var * dt)[:, None, None] * np.eye(2)
        ti, di = associate(
            tr.state[:, :2], tr.label, boxes.center[:, :2], label, self._p["gate_m"]
        )
        matched = boxes.select(di)
        self._weigh_motion(tr, ti, matched)
        self._correct(tr, ti, matched, t0_us)

        missed = np.ones(len(tr), bool)
        missed[ti] = False
        tr.misses[missed] += 1
        dead = missed & (
            (tr.hits < self.min_hits)
            | ((t0_us - tr.last_hit_us > self.max_age_us) & (tr.misses > self.min_misses))
        )
        born = np.ones(len(boxes), bool)
        born[di] = False
        self._tracks = tr.take(~dead).concat(self._birth(boxes.select(born), t0_us))
        self._t_us = t0_us
        self._select_output()

    def predict(self, t_query_us: int) -> Boxes:
        """The output tracks advanced from the latest result's time to t_q (with `hold`:
        at the latest result's time, whatever t_q)."""
        out = self._out
        if self._t_us is None or len(out) == 0:
            return Boxes.empty()
        t_us = self._t_us if self.hold else int(t_query_us)
        tau = (t_us - self._t_us) / US_PER_S
        s = ct.propagate_mean(out.state, tau)
        score = self._out_score
        if self.position_var is not None:
            score = score / (1.0 + self._position_variance(tau) / self.position_var)
        if self.score_decay_s is not None:
            age = np.maximum(t_us - out.last_hit_us, 0) / US_PER_S
            score = score * np.exp(-age / self.score_decay_s)
        return Boxes(
            center=np.column_stack([s[:, ct.X], s[:, ct.Y], out.z]),
            size=out.size.copy(), yaw=_wrap(s[:, ct.YAW]), velocity=s[:, ct.VX:ct.VY + 1].copy(),
            label=out.label.copy(), score=score, attribute=out.attribute.copy(),
            extra={"track_id": out.track_id.copy()},
        )

    # -- internals ----------------------------------------------------------

    def _position_variance(self, tau: float) -> np.ndarray:
        """(n,) trace of each answer's BEV position covariance tau seconds after its
        data time (terms fixed per result by `_select_output`)."""
        pp, pv, vv = self._var_terms
        return pp + 2 * tau * pv + tau**2 * vv

    def _measurement(self, boxes: Boxes) -> np.ndarray:
        return np.column_stack([boxes.center[:, :2], boxes.yaw, boxes.velocity])

    def _noise(self, label: np.ndarray) -> np.ndarray:
        """(n, 5, 5) diagonal measurement covariances by class."""
        p = self._p
        std = np.column_stack([
            p["pos_std_m"][label], p["pos_std_m"][label], p["yaw_std_rad"][label],
            p["vel_std_mps"][label], p["vel_std_mps"][label],
        ])
        return np.einsum("ni,ij->nij", std**2, np.eye(ct.MEAS_DIM))

    def _weigh_motion(self, tr: _Tracks, ti: np.ndarray, det: Boxes) -> None:
        """Standing against moving for the matched tracks (before their correction:
        the likelihoods are of the predictions), and the standing positions updated."""
        if len(ti) == 0 or not self.motion_test:
            return
        label = np.asarray(det.label, np.int64)
        pos_var = self._p["pos_std_m"][label] ** 2
        vel_var = self._p["vel_std_mps"][label] ** 2
        z = np.column_stack([det.center[:, :2], det.velocity])
        axes = [ct.X, ct.Y, ct.VX, ct.VY]
        moving = mt.moving_log_likelihood(
            z, tr.state[ti][:, axes], tr.cov[ti][:, axes][:, :, axes],
            np.column_stack([pos_var, pos_var, vel_var, vel_var]),
        )
        standing = mt.standing_log_likelihood(
            z[:, :2], z[:, 2:], tr.still_xy[ti], tr.still_cov[ti], pos_var, self.still_vel_var
        )
        prior = mt.switched(tr.p_moving[ti], self.switch_prob)
        tr.p_moving[ti] = mt.posterior_moving(prior, moving, standing)
        tr.still_xy[ti], tr.still_cov[ti] = mt.correct_standing(
            tr.still_xy[ti], tr.still_cov[ti], z[:, :2], pos_var
        )

    def _correct(self, tr: _Tracks, ti: np.ndarray, det: Boxes, t0_us: int) -> None:
        if len(ti) == 0:
            return
        z = self._measurement(det)
        z[:, 2] = ct.align_yaw(z[:, 2], tr.state[ti, ct.YAW])
        state, cov = ct.correct(tr.state[ti], tr.cov[ti], z, self._noise(det.label))
        state[:, ct.YAW] = _wrap(state[:, ct.YAW])
        tr.state[ti], tr.cov[ti] = state, cov
        hits = tr.hits[ti] + 1
        w = np.maximum(1.0 / hits, self.smoothing)
        tr.z[ti] += w * (det.center[:, 2] - tr.z[ti])
        tr.size[ti] += w[:, None] * (det.size - tr.size[ti])
        tr.attribute[ti] = det.attribute
        tr.score[ti] = det.score
        tr.hits[ti] = hits
        tr.misses[ti] = 0
        tr.last_hit_us[ti] = t0_us

    def _birth(self, det: Boxes, t0_us: int) -> _Tracks:
        """New tentative tracks, their state the detection itself (so a track's
        first answer at its own data time is the detection unchanged)."""
        n = len(det)
        label = np.asarray(det.label, np.int64)
        state = np.zeros((n, ct.STATE_DIM))
        state[:, :5] = self._measurement(det)[:, [0, 1, 3, 4, 2]]  # -> x, y, vx, vy, yaw
        p = self._p
        var = np.column_stack([
            p["pos_std_m"][label] ** 2, p["pos_std_m"][label] ** 2,
            p["vel_std_mps"][label] ** 2, p["vel_std_mps"][label] ** 2,
            p["yaw_std_rad"][label] ** 2, np.full(n, self.init_yaw_rate_std**2),
        ])
        ids = np.arange(self._next_id, self._next_id + n, dtype=np.int64)
        self._next_id += n
        return _Tracks(
            state=state, cov=np.einsum("ni,ij->nij", var, np.eye(ct.STATE_DIM)), label=label,
            z=det.center[:, 2].astype(np.float64), size=det.size.astype(np.float64),
            attribute=np.asarray(det.attribute, np.int64).copy(),
            score=np.asarray(det.score, np.float64).copy(), hits=np.ones(n, np.int64),
            misses=np.zeros(n, np.int64), last_hit_us=np.full(n, t0_us, np.int64),
            track_id=ids, still_xy=det.center[:, :2].astype(np.float64),
            still_cov=np.einsum("n,ij->nij", p["pos_std_m"][label] ** 2, np.eye(2)),
            p_moving=mt.birth_p_moving(np.asarray(det.velocity, np.float64), self.still_vel_var,
                                       self.moving_prior, self.moving_speed_std),
        )

    def _select_output(self) -> None:
        """Which tracks `predict` reports, and their scores (fixed until the
        next result, so `predict` does no bookkeeping)."""
        tr = self._tracks
        fresh = tr.misses == 0
        confirmed = tr.hits >= self.min_hits
        show = fresh & (confirmed | self.output_tentative)
        if self.output_coasting:
            show |= ~fresh & confirmed
        out = tr.take(show)
        c = out.cov
        # position variance tau after the data time = pp + 2 tau pv + tau^2 vv: P_pp +
        # tau (P_pv + P_vp) + tau^2 P_vv of a moving track (first order in the turn)
        self._var_terms = np.stack([
            c[:, ct.X, ct.X] + c[:, ct.Y, ct.Y], c[:, ct.X, ct.VX] + c[:, ct.Y, ct.VY],
            c[:, ct.VX, ct.VX] + c[:, ct.VY, ct.VY],
        ])
        if self.motion_test:  # standing tracks answer where they stand, not moving
            still = out.p_moving < 0.5
            out.state[still, ct.X:ct.Y + 1] = out.still_xy[still]
            out.state[still, ct.VX:ct.VY + 1] = 0.0
            out.state[still, ct.OMEGA] = 0.0
            self._var_terms[:, still] = 0.0
            self._var_terms[0, still] = out.still_cov[still, 0, 0] + out.still_cov[still, 1, 1]
        self._out = out
        self._out_score = out.score * self.coast_score_factor ** out.misses
