"""Is a track standing or moving? Two hypotheses weighed on every matched detection.

Most of what a camera detector sees stands still (parked cars, cones, barriers, people
waiting), and its tracker's velocity for those is noise: moved to a query time a second
away, a standing object's box walks off its object. So every track also carries a
*standing* hypothesis: a position filter with no velocity (a slow drift only) that
expects the detector's velocity to be about zero. Each matched detection is scored
under both (Gaussian likelihood of the innovation over x, y, vx, vy) and the track's
probability of moving follows by Bayes, with a small chance of switching between
results. A track that is more likely standing answers from its standing position with
zero velocity; a moving one from the coordinated-turn filter, as before. This is a
two-model multiple-model filter without mixing (the models differ only in velocity).
"""

from __future__ import annotations

import numpy as np

_LOG_2PI = np.log(2 * np.pi)


def gaussian_log_pdf(innovation: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """(n,) log N(innovation; 0, cov) for (n, d) innovations and (n, d, d) covariances."""
    sol = np.linalg.solve(cov, innovation[..., None])[..., 0]
    _, logdet = np.linalg.slogdet(cov)
    return -0.5 * ((innovation * sol).sum(-1) + logdet + innovation.shape[-1] * _LOG_2PI)


def posterior_moving(prior: np.ndarray, log_l_moving: np.ndarray,
                     log_l_standing: np.ndarray) -> np.ndarray:
    """P(moving | detection) from P(moving) before it and the two log likelihoods."""
    prior = np.clip(prior, 1e-9, 1 - 1e-9)
    log_odds = np.log(prior) - np.log1p(-prior) + log_l_moving - log_l_standing
    return 1.0 / (1.0 + np.exp(-np.clip(log_odds, -50.0, 50.0)))


def switched(p_moving: np.ndarray, switch_prob: float) -> np.ndarray:
    """P(moving) one result later, before its detection: either state may change."""
    return p_moving * (1 - switch_prob) + (1 - p_moving) * switch_prob


def standing_log_likelihood(z_xy: np.ndarray, z_v: np.ndarray, still_xy: np.ndarray,
                            still_cov: np.ndarray, pos_var: np.ndarray,
                            still_vel_var: float) -> np.ndarray:
    """log p(detection | standing): the centre near the standing position, velocity ~ 0."""
    n = len(z_xy)
    cov = np.zeros((n, 4, 4))
    cov[:, :2, :2] = still_cov + pos_var[:, None, None] * np.eye(2)
    cov[:, 2, 2] = cov[:, 3, 3] = still_vel_var
    return gaussian_log_pdf(np.column_stack([z_xy - still_xy, z_v]), cov)


def moving_log_likelihood(z: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                          meas_var: np.ndarray) -> np.ndarray:
    """log p(detection | moving) for z = (x, y, vx, vy) against the moving filter's
    predicted (n, 4) mean and (n, 4, 4) covariance, with (n, 4) measurement variances."""
    s = cov + np.einsum("ni,ij->nij", meas_var, np.eye(4))
    return gaussian_log_pdf(z - mean, s)


def birth_p_moving(z_v: np.ndarray, still_vel_var: float, moving_prior: float,
                   moving_speed_std: float) -> np.ndarray:
    """P(moving) of a new track from its first detection's velocity alone: about zero
    under 'standing', spread by `moving_speed_std` under 'moving'."""
    n = len(z_v)
    eye = np.broadcast_to(np.eye(2), (n, 2, 2))
    standing = gaussian_log_pdf(z_v, still_vel_var * eye)
    moving = gaussian_log_pdf(z_v, (still_vel_var + moving_speed_std**2) * eye)
    return posterior_moving(np.full(n, moving_prior), moving, standing)


def correct_standing(still_xy: np.ndarray, still_cov: np.ndarray, z_xy: np.ndarray,
                     pos_var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update of the standing position (no velocity) by a detected centre."""
    r = pos_var[:, None, None] * np.eye(2)
    gain = still_cov @ np.linalg.inv(still_cov + r)
    xy = still_xy + np.einsum("nij,nj->ni", gain, z_xy - still_xy)
    cov = (np.eye(2) - gain) @ still_cov
    return xy, (cov + np.swapaxes(cov, 1, 2)) / 2
