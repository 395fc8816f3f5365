"""The coordinated-turn motion model behind the Kalman compensator."""

from __future__ import annotations

import numpy as np

from lasp.shared.compensation import ct_model as ct


def test_straight_and_turning_motion_are_exact():
    s = np.array([
        [1.0, 2.0, 3.0, -4.0, 0.3, 0.0],  # no turn: a straight line
        [10.0, 0.0, 0.0, 5.0, np.pi / 2, 0.5],  # on a circle of radius 10 about the origin
    ])
    out = ct.propagate_mean(s, 2.0)
    np.testing.assert_allclose(out[0], [7.0, -6.0, 3.0, -4.0, 0.3, 0.0])
    np.testing.assert_allclose(out[1, :2], [10 * np.cos(1.0), 10 * np.sin(1.0)], atol=1e-12)
    np.testing.assert_allclose(out[1, 2:4], 5 * np.array([-np.sin(1.0), np.cos(1.0)]), atol=1e-12)
    assert np.isclose(out[1, 4], np.pi / 2 + 1.0)
    np.testing.assert_array_equal(ct.propagate_mean(s, 0.0), s)
    back = ct.propagate_mean(out, -2.0)
    np.testing.assert_allclose(back, s, atol=1e-12)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    s = rng.normal(size=(6, 6)) * [5, 5, 3, 3, 1, 0.5]
    s[0, 5] = 0.0  # the straight-line limit
    s[1, 5] = 1e-7  # and the series branch
    dt = np.array([0.1, 0.3, 0.05, 1.0, 0.5, 2.0])
    jac = ct.transition_jacobian(s, dt)
    eps = 1e-6
    for j in range(6):
        d = np.zeros(6)
        d[j] = eps
        num = (ct.propagate_mean(s + d, dt) - ct.propagate_mean(s - d, dt)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, j], num, atol=1e-6)


def test_correct_pulls_towards_the_measurement_and_keeps_covariance_symmetric():
    s = np.zeros((1, 6))
    p = np.eye(6)[None] * 4.0
    z = np.array([[1.0, -1.0, 0.2, 2.0, 0.0]])
    r = np.eye(5)[None] * 1.0
    s2, p2 = ct.correct(s, p, z, r)
    np.testing.assert_allclose(s2[0, [0, 1, 2, 3, 4]], 0.8 * z[0, [0, 1, 3, 4, 2]])
    np.testing.assert_allclose(p2, np.swapaxes(p2, 1, 2))
    assert np.all(np.linalg.eigvalsh(p2[0]) > 0)
    np.testing.assert_allclose(ct.align_yaw(np.array([3.0, 0.1]), np.array([0.0, 0.0])),
                               [3.0 + np.pi, 0.1])
