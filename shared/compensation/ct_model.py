"""Coordinated-turn motion model, batched over tracks.

State per track: s = [x, y, vx, vy, yaw, omega] in the global frame (m, m/s,
rad, rad/s). The velocity vector turns at the yaw rate omega, and so does the
heading: a constant-velocity model plus a turn ("CV + turn"). Keeping
velocity as a 2D vector (not speed along the heading) makes the detector's
vx, vy, yaw a *linear* measurement and keeps position prediction sane when
velocity and heading disagree (reversing cars, sideways pedestrians, a
detector's flipped yaw). Only the transition is nonlinear in omega; it is
linearised for the covariance (EKF).
"""

from __future__ import annotations

import numpy as np

STATE_DIM = 6
MEAS_DIM = 5  # x, y, yaw, vx, vy
X, Y, VX, VY, YAW, OMEGA = range(STATE_DIM)

# z = H s: the detector measures x, y, yaw, vx, vy.
H = np.zeros((MEAS_DIM, STATE_DIM))
H[0, X] = H[1, Y] = H[2, YAW] = H[3, VX] = H[4, VY] = 1.0

_SMALL_TURN = 1e-4  # |omega·dt| below this uses the Taylor series


def _turn_terms(omega: np.ndarray, dt: np.ndarray):
    """A = sin(ωdt)/ω, B = (1−cos ωdt)/ω and their ω-derivatives, stable at ω → 0."""
    wt = omega * dt
    small = np.abs(wt) < _SMALL_TURN
    w = np.where(small, 1.0, omega)
    s, c = np.sin(wt), np.cos(wt)
    a = np.where(small, dt - omega**2 * dt**3 / 6, s / w)
    b = np.where(small, omega * dt**2 / 2, (1 - c) / w)
    da = np.where(small, -omega * dt**3 / 3, (dt * c * w - s) / w**2)
    db = np.where(small, dt**2 / 2 - omega**2 * dt**4 / 8, (dt * s * w - (1 - c)) / w**2)
    return s, c, a, b, da, db


def propagate_mean(state: np.ndarray, dt: np.ndarray | float) -> np.ndarray:
    """States (T, 6) advanced by dt seconds (scalar or (T,)); exact for the model."""
    dt = np.broadcast_to(np.asarray(dt, dtype=np.float64), state.shape[:1])
    vx, vy, om = state[:, VX], state[:, VY], state[:, OMEGA]
    s, c, a, b, _, _ = _turn_terms(om, dt)
    out = state.copy()
    out[:, X] += a * vx - b * vy
    out[:, Y] += b * vx + a * vy
    out[:, VX] = c * vx - s * vy
    out[:, VY] = s * vx + c * vy
    out[:, YAW] += om * dt
    return out


def transition_jacobian(state: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """d propagate_mean / d state, (T, 6, 6), at the prior state."""
    vx, vy, om = state[:, VX], state[:, VY], state[:, OMEGA]
    s, c, a, b, da, db = _turn_terms(om, dt)
    f = np.broadcast_to(np.eye(STATE_DIM), (len(state), STATE_DIM, STATE_DIM)).copy()
    f[:, X, VX], f[:, X, VY], f[:, X, OMEGA] = a, -b, da * vx - db * vy
    f[:, Y, VX], f[:, Y, VY], f[:, Y, OMEGA] = b, a, db * vx + da * vy
    f[:, VX, VX], f[:, VX, VY], f[:, VX, OMEGA] = c, -s, -dt * (s * vx + c * vy)
    f[:, VY, VX], f[:, VY, VY], f[:, VY, OMEGA] = s, c, dt * (c * vx - s * vy)
    f[:, YAW, OMEGA] = dt
    return f


def process_noise(dt: np.ndarray, accel_std: np.ndarray, yaw_accel_std: np.ndarray) -> np.ndarray:
    """(T, 6, 6) discrete white-noise-acceleration Q: on x/y (linear
    acceleration, m/s²) and on yaw/omega (angular acceleration, rad/s²).
    Scales with dt, so irregular intervals are handled naturally."""
    q4, q3, q2 = dt**4 / 4, dt**3 / 2, dt**2
    qa, qw = accel_std**2, yaw_accel_std**2
    q = np.zeros((len(dt), STATE_DIM, STATE_DIM))
    for p, v, var in ((X, VX, qa), (Y, VY, qa), (YAW, OMEGA, qw)):
        q[:, p, p] = q4 * var
        q[:, p, v] = q[:, v, p] = q3 * var
        q[:, v, v] = q2 * var
    return q


def propagate(
    state: np.ndarray, cov: np.ndarray, dt: np.ndarray, accel_std: np.ndarray,
    yaw_accel_std: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """EKF time update of means (T, 6) and covariances (T, 6, 6) by dt (T,)."""
    f = transition_jacobian(state, dt)
    cov = f @ cov @ np.swapaxes(f, 1, 2) + process_noise(dt, accel_std, yaw_accel_std)
    return propagate_mean(state, dt), cov


def correct(
    state: np.ndarray, cov: np.ndarray, z: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """EKF measurement update with linear H (Joseph form, symmetrised).

    `z` (T, 5) must already have its yaw put within ±pi/2 of the prior's (see
    `align_yaw`), so the innovation is a small angle.
    """
    innov = z - state @ H.T
    innov[:, 2] = (innov[:, 2] + np.pi) % (2 * np.pi) - np.pi
    ph = cov @ H.T  # (T, 6, 5)
    s = H @ ph + r  # (T, 5, 5)
    gain = np.swapaxes(np.linalg.solve(s, np.swapaxes(ph, 1, 2)), 1, 2)  # (T, 6, 5)
    state = state + np.einsum("tij,tj->ti", gain, innov)
    ikh = np.eye(STATE_DIM) - gain @ H
    cov = ikh @ cov @ np.swapaxes(ikh, 1, 2) + gain @ r @ np.swapaxes(gain, 1, 2)
    return state, (cov + np.swapaxes(cov, 1, 2)) / 2


def align_yaw(measured: np.ndarray, prior: np.ndarray) -> np.ndarray:
    """Measured yaw turned by pi where it is more than pi/2 from the prior:
    a camera detector's heading is often right only up to direction, and a
    flipped measurement must not spin the track round (as in AB3DMOT)."""
    d = (measured - prior + np.pi) % (2 * np.pi) - np.pi
    return np.where(np.abs(d) > np.pi / 2, measured + np.pi, measured)
