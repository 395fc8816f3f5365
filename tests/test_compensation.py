"""Compensators: zero-hold, constant velocity, trajectory following, Kalman tracking."""

from __future__ import annotations

import numpy as np
import pytest

from lasp.shared.boxes import Boxes
from lasp.shared.classes import CLASS_INDEX
from lasp.shared.compensation import (
    Compensator,
    ConstantVelocityCompensator,
    TrajectoryCompensator,
    available_methods,
    make_compensator,
)

CAR, PED = CLASS_INDEX["car"], CLASS_INDEX["pedestrian"]
T0 = 1_533_151_603_547_590  # a nuScenes-like data time, int64 microseconds
US = 1_000_000
FIELDS = ("center", "size", "yaw", "velocity", "label", "score", "attribute")


def make_boxes(center, velocity=None, yaw=None, label=CAR, score=0.9, **traj) -> Boxes:
    center = np.atleast_2d(np.asarray(center, np.float64))
    if center.shape[1] == 2:
        center = np.column_stack([center, np.ones(len(center))])
    n = len(center)
    velocity = np.zeros((n, 2)) if velocity is None else np.atleast_2d(velocity).astype(float)
    yaw = np.zeros(n) if yaw is None else np.broadcast_to(np.asarray(yaw, float), (n,)).copy()
    return Boxes(
        center=center, size=np.tile([1.9, 4.6, 1.7], (n, 1)), yaw=yaw, velocity=velocity,
        label=np.broadcast_to(np.asarray(label, np.int64), (n,)).copy(),
        score=np.broadcast_to(np.asarray(score, float), (n,)).copy(),
        attribute=np.zeros(n, np.int64), **traj,
    )


def assert_same_boxes(a: Boxes, b: Boxes, atol: float = 0.0) -> None:
    assert len(a) == len(b)
    for name in FIELDS:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=atol,
                                   err_msg=name)


def arc_boxes(radius=20.0, speed=8.0, step_s=0.5, steps=12, modes=1):
    """One car driving counter-clockwise on a circle about the origin, starting
    at (radius, 0) heading +y, with its exact future as a trajectory."""
    omega = speed / radius
    times = step_s * np.arange(1, steps + 1)
    ang = omega * times
    path = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=-1)
    traj = np.repeat(path[None, None], modes, axis=1)
    prob = np.full((1, modes), 1.0 / modes)
    boxes = make_boxes([radius, 0.0, 1.0], velocity=[0.0, speed], yaw=np.pi / 2,
                       traj=traj, traj_prob=prob, traj_times=times)
    return boxes, omega


# -- interface, registry, empties ---------------------------------------------------------


def test_registry_builds_every_method_with_options():
    # the report's order (the registry's, not pinned here: a new method is one registry
    # line, docs/architecture.md#3-processes): the baseline first, the held tracker just
    # before the tracker, and the shipped methods in their rows' order
    methods = available_methods()
    assert methods[0] == "zero-hold"
    assert methods.index("kalman-held") + 1 == methods.index("kalman")
    shipped = ["zero-hold", "constant-velocity", "kalman-held", "kalman", "trajectory"]
    assert [m for m in methods if m in shipped] == shipped
    for name in available_methods():
        comp = make_compensator(name)
        assert isinstance(comp, Compensator) and comp.name == name
    assert make_compensator("kalman", min_hits=3).min_hits == 3
    assert make_compensator("kalman-held", min_hits=3).hold  # the tracker with `hold`
    assert not make_compensator("kalman").hold
    assert make_compensator("trajectory", min_displacement_m=0.5).min_displacement_m == 0.5
    with pytest.raises(ValueError, match="unknown"):
        make_compensator("oracle")
    with pytest.raises(TypeError):
        make_compensator("zero-hold", min_hits=3)
    with pytest.raises(ValueError, match="unknown class"):
        make_compensator("kalman", class_params={"spaceship": {"gate_m": 1.0}})


@pytest.mark.parametrize("name", ["zero-hold", "constant-velocity", "kalman-held", "kalman",
                                  "trajectory"])
def test_empty_inputs_everywhere(name):
    comp = make_compensator(name)
    assert comp.data_time_us is None
    assert len(comp.predict(T0)) == 0  # before any update
    comp.update(Boxes.empty(), T0)
    assert comp.data_time_us == T0
    assert len(comp.predict(T0 + US)) == 0
    empty_traj = make_boxes(np.zeros((0, 3)), traj=np.zeros((0, 6, 12, 2)),
                            traj_prob=np.zeros((0, 6)), traj_times=0.5 * np.arange(1, 13))
    comp.update(empty_traj, T0 + US)
    assert len(comp.predict(T0 + 2 * US)) == 0
    comp.update(make_boxes([[0, 0, 1]], velocity=[[1, 0]]), T0 + 2 * US)
    assert len(comp.predict(T0 + 3 * US)) == 1
    comp.update(Boxes.empty(), T0 + 3 * US)  # an empty result after boxes
    # the latest result is empty, so the answer is: no old box is kept (the Kalman tracker
    # coasts confirmed tracks only, and one hit leaves its track tentative)
    assert len(comp.predict(T0 + 4 * US)) == 0


@pytest.mark.parametrize("name", ["zero-hold", "constant-velocity", "kalman-held", "kalman",
                                  "trajectory"])
def test_reset_forgets_everything(name):
    comp = make_compensator(name)
    comp.update(make_boxes([[0, 0, 1], [10, 0, 1]]), T0)
    assert len(comp.predict(T0)) == 2
    comp.reset()
    assert comp.data_time_us is None and len(comp.predict(T0)) == 0
    comp.update(make_boxes([[5, 5, 1]]), T0 - US)  # a new scene may start earlier in time
    assert comp.data_time_us == T0 - US and len(comp.predict(T0 - US)) == 1


@pytest.mark.parametrize("name", ["zero-hold", "constant-velocity", "kalman-held", "kalman",
                                  "trajectory"])
def test_zero_age_is_the_identity(name):
    boxes, _ = arc_boxes(modes=3)
    boxes = make_boxes(
        np.array([[20.0, 0, 1], [-30, 5, 0.5], [0, 40, 1.2]]),
        velocity=np.array([[0, 8.0], [1.0, -0.5], [0, 0]]), yaw=np.array([np.pi / 2, -0.3, 2.9]),
        label=np.array([CAR, PED, CAR]), score=np.array([0.9, 0.4, 0.7]),
        traj=np.repeat(boxes.traj, 3, axis=0) + np.arange(3)[:, None, None, None] * 7.0,
        traj_prob=np.array([[0.2, 0.5, 0.3]] * 3), traj_times=boxes.traj_times,
    )
    comp = make_compensator(name)
    comp.update(boxes, T0)
    out = comp.predict(T0)
    if name.startswith("kalman"):  # ranks by how sure each place is: scores fall, nothing else
        assert np.all(out.score < boxes.score)
        out = Boxes(out.center, out.size, out.yaw, out.velocity, out.label, boxes.score,
                    out.attribute)
    assert_same_boxes(out, boxes)


@pytest.mark.parametrize("name", ["zero-hold", "constant-velocity", "trajectory"])
def test_older_results_are_not_taken(name):
    comp = make_compensator(name)
    comp.update(make_boxes([[0, 0, 1]]), T0)
    comp.update(make_boxes([[9, 9, 1], [1, 1, 1]]), T0 - 100_000)
    assert comp.data_time_us == T0 and len(comp.predict(T0)) == 1
    assert comp.stale_updates == 1


# -- zero-hold, constant velocity -------------------------------------------------------------


def test_zero_hold_returns_the_latest_detections_unchanged():
    boxes = make_boxes([[1, 2, 3], [4, 5, 6]], velocity=[[10, 0], [0, -3]])
    comp = make_compensator("zero-hold")
    comp.update(make_boxes([[0, 0, 0]]), T0 - 50_000)
    comp.update(boxes, T0)
    for dt_us in (0, 1, 330_000, 5 * US):
        assert comp.predict(T0 + dt_us) is boxes


def test_constant_velocity_moves_by_velocity_times_age():
    boxes, _ = arc_boxes()
    boxes = make_boxes([[1, 2, 3], [4, 5, 6]], velocity=[[10, 0], [-2.5, 3]], yaw=[0.3, -2],
                       traj=np.repeat(boxes.traj, 2, axis=0), traj_prob=np.ones((2, 1)),
                       traj_times=boxes.traj_times)
    comp = ConstantVelocityCompensator()
    comp.update(boxes, T0)
    dt_us = 437_500
    out = comp.predict(T0 + dt_us)
    dt = dt_us / US
    np.testing.assert_array_equal(out.center[:, :2], boxes.center[:, :2] + boxes.velocity * dt)
    np.testing.assert_array_equal(out.center[:, 2], boxes.center[:, 2])
    np.testing.assert_array_equal(out.yaw, boxes.yaw)  # yaw is not turned
    np.testing.assert_array_equal(out.velocity, boxes.velocity)
    np.testing.assert_array_equal(out.traj_times, boxes.traj_times - dt)  # re-based to t_q
    np.testing.assert_array_equal(boxes.center, [[1, 2, 3], [4, 5, 6]])  # input untouched
    back = comp.predict(T0 - dt_us)  # before the data time: extrapolated backwards
    np.testing.assert_allclose(back.center[:, :2], boxes.center[:, :2] - boxes.velocity * dt)


# -- trajectory -------------------------------------------------------------------------------


def test_trajectory_follows_an_arc_with_yaw_along_the_path():
    boxes, omega = arc_boxes(radius=20.0, speed=8.0)
    comp = TrajectoryCompensator()
    comp.update(boxes, T0)
    for tau in boxes.traj_times:  # on every waypoint: exactly on the arc
        out = comp.predict(T0 + round(tau * US))
        ang = omega * tau
        np.testing.assert_allclose(out.center[0, :2], 20 * np.array([np.cos(ang), np.sin(ang)]),
                                   atol=1e-9)
        # mid-segment: the yaw is the chord's direction = the tangent at the chord's middle
        mid = comp.predict(T0 + round((tau - 0.25) * US))
        assert abs(np.angle(np.exp(1j * (mid.yaw[0] - (omega * (tau - 0.25) + np.pi / 2))))) < 1e-9
    cv = ConstantVelocityCompensator()
    cv.update(boxes, T0)
    tau = 3.0
    truth = 20 * np.array([np.cos(omega * tau), np.sin(omega * tau)])
    err_traj = np.linalg.norm(comp.predict(T0 + 3 * US).center[0, :2] - truth)
    err_cv = np.linalg.norm(cv.predict(T0 + 3 * US).center[0, :2] - truth)
    assert err_traj < 1e-9 < 3.0 < err_cv
    out = comp.predict(T0 + 3 * US)
    assert abs(out.yaw[0] - (np.pi / 2 + omega * 3.25)) < 1e-9  # segment 3.0 s -> 3.5 s
    assert out.center[0, 2] == boxes.center[0, 2]


def test_trajectory_interpolates_linearly_between_waypoints():
    boxes, _ = arc_boxes()
    comp = TrajectoryCompensator()
    comp.update(boxes, T0)
    w = boxes.traj[0, 0]
    out = comp.predict(T0 + 1_200_000)  # 1.2 s: 40% of the way from 1.0 s to 1.5 s
    np.testing.assert_allclose(out.center[0, :2], w[1] + 0.4 * (w[2] - w[1]), atol=1e-12)
    np.testing.assert_allclose(out.velocity[0], (w[2] - w[1]) / 0.5, atol=1e-12)
    seg = w[2] - w[1]
    assert np.isclose(out.yaw[0], np.arctan2(seg[1], seg[0]))
    first = comp.predict(T0 + 100_000)  # before the first waypoint: from the box centre
    np.testing.assert_allclose(first.center[0, :2],
                               boxes.center[0, :2] + 0.2 * (w[0] - boxes.center[0, :2]))


def test_trajectory_extrapolates_beyond_the_horizon():
    boxes, _ = arc_boxes(step_s=0.5, steps=12)  # horizon 6 s
    comp = TrajectoryCompensator()
    comp.update(boxes, T0)
    w = boxes.traj[0, 0]
    last_vel = (w[-1] - w[-2]) / 0.5
    out = comp.predict(T0 + 7_500_000)
    np.testing.assert_allclose(out.center[0, :2], w[-1] + 1.5 * last_vel, atol=1e-9)
    np.testing.assert_allclose(out.velocity[0], last_vel, atol=1e-12)
    assert np.isclose(out.yaw[0], np.arctan2(last_vel[1], last_vel[0]))


def standing_box(seed: int, scatter_m: float, steps: int) -> Boxes:
    """A box at (5, 5) with yaw 1.234 whose one mode's waypoints (every 0.5 s) scatter
    uniformly by up to `scatter_m` around it."""
    rng = np.random.default_rng(seed)
    scatter = rng.uniform(-scatter_m, scatter_m, size=(1, 1, steps, 2))
    return make_boxes([[5.0, 5.0, 1.0]], yaw=1.234, traj=np.array([5.0, 5.0]) + scatter,
                      traj_prob=np.ones((1, 1)), traj_times=0.5 * np.arange(1, steps + 1))


def test_trajectory_holds_the_detected_yaw_for_static_objects():
    boxes = standing_box(seed=0, scatter_m=0.03, steps=12)
    comp = TrajectoryCompensator()
    comp.update(boxes, T0)
    for tau_us in (100_000, 1_700_000, 6_000_000, 9_000_000):
        out = comp.predict(T0 + tau_us)
        assert out.yaw[0] == 1.234
        if tau_us <= 6_000_000:  # within the horizon it stays put (beyond, the jitter extrapolates)
            assert np.linalg.norm(out.center[0, :2] - 5.0) < 0.1


def test_trajectory_keeps_the_last_heading_when_stopping():
    times = 0.5 * np.arange(1, 7)
    path = np.array([[2.0, 0], [4, 0], [5, 0], [5.02, 0], [5.03, 0], [5.03, 0]])  # drives +x
    boxes = make_boxes([[0.0, 0.0, 1.0]], yaw=0.4, traj=path[None, None],
                       traj_prob=np.ones((1, 1)), traj_times=times)
    comp = TrajectoryCompensator()
    comp.update(boxes, T0)
    for tau_us in (700_000, 2_100_000, 2_900_000, 8_000_000):
        assert abs(comp.predict(T0 + tau_us).yaw[0]) < 1e-12  # +x, never back to 0.4


def test_trajectory_uses_the_most_probable_mode():
    times = np.array([1.0, 2.0])
    modes = np.array([[[1.0, 0], [2, 0]], [[0, 1.0], [0, 2]], [[-1.0, 0], [-2, 0]]])
    boxes = make_boxes([[0, 0, 1], [0, 0, 1]], traj=np.stack([modes, modes]),
                       traj_prob=np.array([[0.2, 0.5, 0.3], [0.6, 0.1, 0.3]]), traj_times=times)
    comp = TrajectoryCompensator()
    comp.update(boxes, T0)
    out = comp.predict(T0 + 1_500_000)
    np.testing.assert_allclose(out.center[:, :2], [[0, 1.5], [1.5, 0]])
    np.testing.assert_allclose(out.yaw, [np.pi / 2, 0])
    np.testing.assert_allclose(out.velocity, [[0, 1], [1, 0]])


def test_trajectory_falls_back_to_constant_velocity():
    no_traj = make_boxes([[0, 0, 1], [3, 3, 1]], velocity=[[2, 0], [0, -1]], yaw=[0.1, 0.2])
    comp, cv = TrajectoryCompensator(), ConstantVelocityCompensator()
    comp.update(no_traj, T0)
    cv.update(no_traj, T0)
    assert_same_boxes(comp.predict(T0 + 700_000), cv.predict(T0 + 700_000))

    boxes, _ = arc_boxes()
    traj = np.repeat(boxes.traj, 2, axis=0)
    traj[1, 0, 4] = np.nan  # the second box has no usable trajectory
    mixed = make_boxes([[20, 0, 1], [3, 3, 1]], velocity=[[0, 8], [0, -1]], yaw=[np.pi / 2, 0.2],
                       traj=traj, traj_prob=np.ones((2, 1)), traj_times=boxes.traj_times)
    comp.update(mixed, T0 + US)
    out = comp.predict(T0 + 2 * US)
    np.testing.assert_allclose(out.center[1], [3, 2, 1])
    assert out.yaw[1] == 0.2
    np.testing.assert_allclose(out.center[0, :2], traj[0, 0, 1])


def test_trajectory_rejects_unordered_step_times():
    boxes, _ = arc_boxes(steps=3)
    bad = make_boxes(boxes.center, traj=boxes.traj, traj_prob=boxes.traj_prob,
                     traj_times=np.array([0.5, 1.5, 1.0]))
    comp = TrajectoryCompensator()
    comp.update(boxes, T0)
    with pytest.raises(ValueError, match="increasing"):
        comp.update(bad, T0 + US)
    assert comp.data_time_us == T0  # the previous result is still held


def test_trajectory_ignores_waypoint_scatter_below_a_metre() -> None:
    """A standing car whose predicted waypoints scatter by half a metre (the LASP model's
    own jitter) keeps its detected yaw; it would take the scatter's direction under the
    old 0.1 m threshold."""
    boxes = standing_box(seed=1, scatter_m=0.4, steps=4)
    comp = TrajectoryCompensator()
    comp.update(boxes, T0)
    assert all(comp.predict(T0 + t).yaw[0] == 1.234 for t in (200_000, 900_000, 1_800_000))
    loose = TrajectoryCompensator(min_displacement_m=0.1)
    loose.update(boxes, T0)
    assert any(loose.predict(T0 + t).yaw[0] != 1.234 for t in (200_000, 900_000, 1_800_000))
