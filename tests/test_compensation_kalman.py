"""The Kalman tracking compensator: accuracy on a synthetic stream, identity,
class-pure association, births and deaths, scores."""

from __future__ import annotations

import numpy as np
import pytest

from lasp.shared.boxes import Boxes
from lasp.shared.classes import CLASS_INDEX
from lasp.shared.compensation import KalmanCompensator, make_compensator
from lasp.shared.compensation import ct_model as ct

CAR, PED, BUS = CLASS_INDEX["car"], CLASS_INDEX["pedestrian"], CLASS_INDEX["bus"]
T0 = 1_533_151_603_547_590
US = 1_000_000


def boxes_at(xy, vel, yaw, label, score=0.8) -> Boxes:
    n = len(xy)
    return Boxes(
        center=np.column_stack([xy, np.full(n, 1.0)]), size=np.tile([1.9, 4.6, 1.7], (n, 1)),
        yaw=np.asarray(yaw, float), velocity=np.asarray(vel, float),
        label=np.broadcast_to(np.asarray(label, np.int64), (n,)).copy(),
        score=np.broadcast_to(np.asarray(score, float), (n,)).copy(),
        attribute=np.zeros(n, np.int64),
    )


class World:
    """Three cars on circles, two on straight roads, one walking pedestrian."""

    circles = np.array([[0.0, 0.0], [60.0, 0.0], [0.0, 60.0]])  # centres; radius 15 m, 8 m/s
    radius, speed = 15.0, 8.0
    lines_p0 = np.array([[-50.0, -40.0], [80.0, 40.0], [30.0, 30.0]])
    lines_v = np.array([[10.0, 0.0], [-7.0, 3.0], [1.0, 1.0]])
    label = np.array([CAR, CAR, CAR, CAR, CAR, PED])

    def state(self, t: float):
        """Ground-truth (xy, velocity, yaw) of all objects at t seconds."""
        omega = self.speed / self.radius
        phase = np.array([0.0, 2.0, 4.0]) + omega * t
        xy_c = self.circles + self.radius * np.column_stack([np.cos(phase), np.sin(phase)])
        v_c = self.speed * np.column_stack([-np.sin(phase), np.cos(phase)])
        xy_l = self.lines_p0 + self.lines_v * t
        xy = np.vstack([xy_c, xy_l])
        vel = np.vstack([v_c, self.lines_v])
        return xy, vel, np.arctan2(vel[:, 1], vel[:, 0])

    def detections(self, t: float, rng: np.random.Generator) -> Boxes:
        xy, vel, yaw = self.state(t)
        n = len(xy)
        return boxes_at(xy + rng.normal(0, 0.3, (n, 2)), vel + rng.normal(0, 0.5, (n, 2)),
                        yaw + rng.normal(0, 0.05, n), self.label)


def nearest(xy_out: np.ndarray, xy_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.linalg.norm(xy_out[:, None] - xy_true[None], axis=-1)
    return d.argmin(axis=1), d.min(axis=1)


def test_kalman_beats_zero_hold_and_keeps_identity_on_irregular_noisy_stream():
    rng = np.random.default_rng(7)
    world = World()
    kalman, hold = make_compensator("kalman"), make_compensator("zero-hold")
    t, ids_of = 0.0, {}
    err_k, err_h = [], []
    for step in range(40):
        t += rng.uniform(0.08, 0.35)  # detections arrive at irregular times
        t_us = T0 + round(t * US)
        det = world.detections(t, rng)
        kalman.update(det, t_us)
        hold.update(det, t_us)
        out = kalman.predict(t_us)
        obj, dist = nearest(out.center[:, :2], world.state(t)[0])
        assert len(out) == 6 and np.all(dist < 1.5)
        for o, tid in zip(obj, out.extra["track_id"], strict=True):
            ids_of.setdefault(int(o), set()).add(int(tid))
        if step >= 10:
            for tau in (0.2, 0.5):
                truth = world.state(t + tau)[0]
                q_us = t_us + round(tau * US)
                for comp, errs in ((kalman, err_k), (hold, err_h)):
                    pred = comp.predict(q_us)
                    errs.append(nearest(truth, pred.center[:, :2])[1].mean())
    assert all(len(ids) == 1 for ids in ids_of.values()), ids_of  # one track per object
    assert len(set().union(*ids_of.values())) == 6  # and no track serves two objects
    assert np.mean(err_k) < 0.3 * np.mean(err_h)
    assert np.mean(err_k) < 0.6


def test_kalman_follows_a_turn_better_than_a_straight_line():
    """The yaw rate is estimated: on a circle, prediction bends with it."""
    rng = np.random.default_rng(3)
    world = World()
    kalman, cv = make_compensator("kalman"), make_compensator("constant-velocity")
    t = 0.0
    for _ in range(40):
        t += rng.uniform(0.08, 0.35)
        det = world.detections(t, rng)
        kalman.update(det, T0 + round(t * US))
        cv.update(det, T0 + round(t * US))
    truth = world.state(t + 1.0)[0][:3]  # the three circling cars, 1 s ahead
    q_us = T0 + round((t + 1.0) * US)
    err_k = nearest(truth, kalman.predict(q_us).center[:, :2])[1].mean()
    err_cv = nearest(truth, cv.predict(q_us).center[:, :2])[1].mean()
    assert err_k < err_cv


def test_association_never_crosses_classes():
    comp = KalmanCompensator(min_hits=1, position_var_m2=None)
    comp.update(boxes_at([[0.0, 0.0]], [[0, 0]], [0], CAR, 0.9), T0)
    car_id = comp.predict(T0).extra["track_id"][0]
    comp.update(boxes_at([[0.0, 0.1]], [[0, 0]], [0], PED, 0.6), T0 + 100_000)
    out = comp.predict(T0 + 100_000)
    assert sorted(out.label.tolist()) == [CAR, PED]
    car = out.label == CAR
    assert out.extra["track_id"][car][0] == car_id
    assert out.extra["track_id"][~car][0] != car_id
    assert out.score[car][0] == pytest.approx(0.45)  # the car coasts, at half its score
    assert out.score[~car][0] == 0.6


def test_births_coasting_and_deaths():
    comp = KalmanCompensator(min_hits=2, max_age_s=1.0, coast_score_factor=0.5,
                             position_var_m2=None)
    det = boxes_at([[0.0, 0.0], [50.0, 0.0]], [[10, 0], [0, 0]], [0, 0], [CAR, BUS], 0.8)
    comp.update(det, T0)
    assert len(comp.predict(T0)) == 2  # tentative tracks are reported at once
    comp.update(det.select(np.array([1])), T0 + 100_000)  # the car is missed: tentative, dropped
    out = comp.predict(T0 + 100_000)
    assert out.label.tolist() == [BUS] and comp.num_tracks == 1
    comp.update(det.select(np.array([1])), T0 + 200_000)  # bus confirmed (2 hits)
    bus_id = comp.predict(T0 + 200_000).extra["track_id"][0]
    for k, t_us in enumerate((T0 + 500_000, T0 + 900_000, T0 + 1_200_000), start=1):
        comp.update(Boxes.empty(), t_us)  # the bus is missed: it coasts with a falling score
        out = comp.predict(t_us)
        assert out.extra["track_id"].tolist() == [bus_id]
        assert out.score[0] == pytest.approx(0.8 * 0.5**k)
    comp.update(Boxes.empty(), T0 + 1_300_000)  # 1.1 s since its last match: dead
    assert len(comp.predict(T0 + 1_300_000)) == 0 and comp.num_tracks == 0
    comp.update(det.select(np.array([1])), T0 + 1_400_000)  # a new track, a new id
    assert comp.predict(T0 + 1_400_000).extra["track_id"][0] != bus_id


def test_at_one_result_a_second_a_track_outlives_min_misses_misses():
    """At 1 Hz, max_age_s = 1 alone would kill every confirmed track at its first miss
    (the next result is already 2 s after its last match): `min_misses` keeps it through
    that many missed results, and the next one ends it."""
    comp = KalmanCompensator(min_hits=2, max_age_s=1.0, min_misses=2)
    det = boxes_at([[50.0, 0.0]], [[0, 0]], [0], BUS, 0.8)
    comp.update(det, T0)
    comp.update(det, T0 + US)  # confirmed
    for k in (2, 3):  # two missed results, 1 s apart: it coasts
        comp.update(Boxes.empty(), T0 + k * US)
        assert comp.num_tracks == 1, k
    comp.update(Boxes.empty(), T0 + 4 * US)  # the third miss: gone
    assert comp.num_tracks == 0
    legacy = KalmanCompensator(min_hits=2, max_age_s=1.0, min_misses=0)
    legacy.update(det, T0)
    legacy.update(det, T0 + US)
    legacy.update(Boxes.empty(), T0 + 2 * US + 100_000)  # a 1.1 s gap (0.9 FPS)
    assert legacy.num_tracks == 0  # what max_age_s alone did


def test_tentative_tracks_can_be_hidden():
    comp = KalmanCompensator(min_hits=2, output_tentative=False)
    det = boxes_at([[0.0, 0.0]], [[10, 0]], [0], CAR)
    comp.update(det, T0)
    assert len(comp.predict(T0)) == 0
    moved = boxes_at([[1.0, 0.0]], [[10, 0]], [0], CAR)
    comp.update(moved, T0 + 100_000)
    assert len(comp.predict(T0 + 100_000)) == 1


def test_gate_separates_far_detections():
    comp = KalmanCompensator(min_hits=1, output_coasting=False)
    comp.update(boxes_at([[0.0, 0.0]], [[0, 0]], [0], CAR), T0)
    first = comp.predict(T0).extra["track_id"][0]
    comp.update(boxes_at([[4.5, 0.0]], [[0, 0]], [0], CAR), T0 + 100_000)  # car gate 4 m
    out = comp.predict(T0 + 100_000)
    assert out.extra["track_id"].tolist() != [first] and len(out) == 1


def test_prediction_is_the_track_mean_advanced_and_idempotent():
    comp = KalmanCompensator()
    det = boxes_at([[0.0, 0.0]], [[10.0, 0.0]], [0.0], CAR)
    comp.update(det, T0)
    out = comp.predict(T0 + 500_000)
    np.testing.assert_allclose(out.center[0], [5.0, 0.0, 1.0])  # no yaw rate yet: straight
    np.testing.assert_allclose(out.velocity[0], [10.0, 0.0])
    again = comp.predict(T0 + 500_000)
    np.testing.assert_array_equal(out.center, again.center)  # predict holds no state
    out.center[:] = 99.0  # the answer is the caller's to keep
    np.testing.assert_allclose(comp.predict(T0 + 500_000).center[0], [5.0, 0.0, 1.0])


def test_flipped_heading_measurement_does_not_spin_the_track():
    comp = KalmanCompensator()
    t_us = T0
    for k in range(8):
        yaw = np.pi if k % 3 == 2 else 0.0  # every third detection has its heading flipped
        comp.update(boxes_at([[k * 1.0, 0.0]], [[10.0, 0.0]], [yaw], CAR), t_us)
        t_us += 100_000
    out = comp.predict(t_us)
    assert abs(out.yaw[0]) < 0.05


def test_score_decay_by_age_when_asked():
    comp = KalmanCompensator(score_decay_s=0.5, position_var_m2=None)
    comp.update(boxes_at([[0.0, 0.0]], [[0, 0]], [0], CAR, 0.8), T0)
    assert comp.predict(T0).score[0] == pytest.approx(0.8)
    assert comp.predict(T0 + 500_000).score[0] == pytest.approx(0.8 * np.exp(-1))


def test_stale_results_are_not_taken_and_labels_are_checked():
    comp = KalmanCompensator()
    comp.update(boxes_at([[0.0, 0.0]], [[0, 0]], [0], CAR), T0)
    comp.update(boxes_at([[9.0, 9.0]], [[0, 0]], [0], CAR), T0 - 1)
    assert comp.stale_updates == 1 and comp.data_time_us == T0 and comp.num_tracks == 1
    with pytest.raises(ValueError, match="label"):
        comp.update(boxes_at([[0.0, 0.0]], [[0, 0]], [0], 42), T0 + 1)


def _stream(comp: KalmanCompensator, xy_of, vel_of, steps: int, rng, dt_s: float = 0.55):
    """Feed `steps` detections of one car (centre jitter 0.5 m), 0.55 s apart as at Orin;
    returns the time of the last one."""
    t_us = T0
    for k in range(steps):
        t = k * dt_s
        t_us = T0 + round(t * US)
        comp.update(boxes_at([xy_of(t) + rng.normal(0, 0.5, 2)], [vel_of(t)], [0.0], CAR), t_us)
    return t_us


def test_a_standing_car_with_a_noisy_velocity_stays_where_it_stands():
    """A parked car whose detected velocity is small noise: with the motion test the
    track is found standing and its answer a second later is its averaged position; without
    it, position jitter read as velocity carries the box off."""
    errors = {}
    for on in (True, False):
        rng = np.random.default_rng(3)
        comp = KalmanCompensator(motion_test=on)
        last = _stream(comp, lambda t: np.array([20.0, 5.0]),
                       lambda t, r=rng: r.normal(0, 0.15, 2), steps=12, rng=rng)
        out = comp.predict(last + US)
        errors[on] = np.linalg.norm(out.center[0, :2] - [20.0, 5.0])
        if on:
            np.testing.assert_array_equal(out.velocity[0], [0.0, 0.0])
    assert errors[True] < 0.4 and errors[True] < errors[False] / 2, errors


def test_a_moving_car_is_moved_even_when_the_detector_says_it_stands():
    """A car at 6 m/s whose detector velocity is zero (what a camera detector often gives
    a mover): the centres disagree with 'standing', the track is found moving and it is
    moved to the query time by the velocity its positions give (less than that: the
    detector's zero still pulls on it), so it ends far nearer the car than where it
    was last seen."""
    rng = np.random.default_rng(5)
    comp = KalmanCompensator()
    truth = lambda t: np.array([6.0 * t, 0.0])  # noqa: E731
    last = _stream(comp, truth, lambda t: np.zeros(2), steps=10, rng=rng)
    t_last = (last - T0) / US
    out = comp.predict(last + round(0.9 * US))
    assert len(out) == 1 and out.velocity[0, 0] > 3.0
    error = np.linalg.norm(out.center[0, :2] - truth(t_last + 0.9))
    held = np.linalg.norm(truth(t_last) - truth(t_last + 0.9))  # 5.4 m
    assert error < held / 2, (error, held)


def test_the_held_tracker_answers_where_its_track_stood_at_its_data_time():
    """`kalman-held`: the same tracker, not moved to the query time. A car at 10 m/s asked
    0.8 s after its latest detection: held answers the track's filtered position at that
    detection's time (whatever the query time), kalman moves it on by about v * dt."""
    truth = lambda t: np.array([10.0 * t, 0.0])  # noqa: E731
    vel = lambda t: np.array([10.0, 0.0])  # noqa: E731
    moved, held = KalmanCompensator(), make_compensator("kalman-held")
    last = _stream(moved, truth, vel, steps=8, rng=np.random.default_rng(7))
    assert _stream(held, truth, vel, steps=8, rng=np.random.default_rng(7)) == last
    assert held.hold and held.name == "kalman-held" and held.data_time_us == last
    dt = 0.8
    filtered = moved.predict(last)  # the track as it stands at its data time
    h, m = held.predict(last + round(dt * US)), moved.predict(last + round(dt * US))
    assert len(h) == len(m) == 1
    for field in ("center", "velocity", "yaw", "score", "size"):
        np.testing.assert_array_equal(getattr(h, field), getattr(filtered, field), field)
    np.testing.assert_array_equal(h.extra["track_id"], m.extra["track_id"])
    np.testing.assert_array_equal(held.predict(last + 3 * US).center, h.center)
    t_last = (last - T0) / US
    assert np.linalg.norm(h.center[0, :2] - truth(t_last)) < 0.5  # filtered: near the car then
    shift = m.center[0, :2] - h.center[0, :2]
    np.testing.assert_allclose(shift, h.velocity[0] * dt, atol=0.1)  # ~8 m along x
    assert shift[0] > 7.0
    assert m.score[0] < h.score[0]  # a second ahead its place is less certain: ranked lower


@pytest.mark.parametrize("bad", [
    {"still_vel_std_mps": 0.0}, {"moving_speed_std_mps": -1.0}, {"still_drift_std_mps": -0.1},
    {"moving_prior": 1.0}, {"switch_prob": 1.0}, {"position_var_m2": 0.0},
])
def test_motion_test_settings_are_checked(bad):
    with pytest.raises(ValueError):
        KalmanCompensator(**bad)


def test_an_answer_whose_place_is_less_certain_ranks_lower():
    """Same detector score: a settled standing car keeps nearly all of it, a new car
    (one detection, its velocity unknown) a second ahead far less, and the factor is
    1 / (1 + trace of the predicted position covariance / position_var_m2)."""
    rng = np.random.default_rng(1)
    comp = KalmanCompensator(position_var_m2=8.0)
    t_us = T0
    for _ in range(7):  # a parked car, seen seven times
        seen = np.array([20.0, 0.0]) + rng.normal(0, 0.3, 2)
        comp.update(boxes_at([seen], [[0, 0]], [0], CAR), t_us)
        t_us += 550_000
    both = boxes_at([[20.0, 0.0], [60.0, 0.0]], [[0, 0], [6, 0]], [0, 0], CAR, 0.8)
    comp.update(both, t_us)  # and a new one, moving
    out = comp.predict(t_us + US)
    settled, new = np.argmin(out.center[:, 0]), np.argmax(out.center[:, 0])
    assert out.score[settled] > 0.75 > 0.5 > out.score[new]
    implied, by_hand, still = _score_variance(comp, t_us)
    assert still[settled] and not still[new]
    np.testing.assert_allclose(implied, by_hand, rtol=1e-6)
    # what that means: the settled car's place is known to well under its noise (0.3 m a
    # look, seven looks) at any horizon; the new car's grows, faster the further ahead
    assert np.ptp(implied[:, settled]) < 1e-9 and implied[0, settled] < 2 * 0.3**2
    assert np.all(np.diff(implied[:, new]) > 0)
    # a car tracked while it moves: its place and velocity errors are correlated, so the
    # cross term of F P F^T counts too
    comp = KalmanCompensator(position_var_m2=8.0)
    for k in range(6):
        seen = np.array([8.0 * 0.55 * k, 5.0]) + rng.normal(0, 0.3, 2)
        comp.update(boxes_at([seen], [[8.0, 0.0]], [0], CAR), T0 + k * 550_000)
    implied, by_hand, still = _score_variance(comp, T0 + 5 * 550_000)
    assert not still.any() and np.abs(comp._out.cov[:, ct.X, ct.VX]).min() > 1e-3
    np.testing.assert_allclose(implied, by_hand, rtol=1e-6)


def _score_variance(comp: KalmanCompensator, t_us: int, taus=(0.0, 0.5, 1.0, 2.0)):
    """(implied, by_hand, still): per horizon tau (rows) and answer, the variance that the
    score factor 1 / (1 + var / position_var_m2) stands for, and the trace of the predicted
    position covariance worked out by hand from the tracks' covariances: a moving track's
    is the position block of F P F^T (constant velocity, x += tau vx); a standing one
    answers where it stands, with the covariance of that place."""
    var = comp.position_var
    ranked = [comp.predict(t_us + int(tau * US)).score for tau in taus]
    comp.position_var = None
    plain = [comp.predict(t_us + int(tau * US)).score for tau in taus]
    comp.position_var = var
    implied = np.array([var * (p / r - 1.0) for r, p in zip(ranked, plain, strict=True)])
    tracks = comp._out
    still = tracks.p_moving < 0.5
    by_hand = []
    for tau in taus:
        f = np.eye(tracks.cov.shape[1])
        f[ct.X, ct.VX] = f[ct.Y, ct.VY] = tau
        cov = f @ tracks.cov @ f.T
        by_hand.append(np.where(still, np.trace(tracks.still_cov, axis1=1, axis2=2),
                                cov[:, ct.X, ct.X] + cov[:, ct.Y, ct.Y]))
    return implied, np.array(by_hand), still
