"""bench/trajectory_on_tracks.py: the tracker's tracks moved by the model's modes.

The diagnosis is only worth its table if its `chosen` row really follows the most
probable mode from the tracks' own positions, its `nearest` row the mode that agrees
with the track's velocity, and standing tracks stay where the tracker holds them.
"""

from __future__ import annotations

import importlib.util
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_compensation_kalman import boxes_at

from lasp.shared.classes import CLASS_INDEX
from lasp.shared.compensation import KalmanCompensator

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "trajectory_on_tracks.py"
CAR = CLASS_INDEX["car"]
T0 = 1_533_151_603_547_590
GAP_US = 556_000  # Orin's frame interval
TIMES = np.array([0.5, 1.0, 1.5, 2.0])


@pytest.fixture(scope="module")
def tot():
    spec = importlib.util.spec_from_file_location("trajectory_on_tracks", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def stream(k: int):
    """Frame k: a car at 6 m/s along x and a parked car; each box's modes are a left turn
    (y at 2 m/s, the most probable) and straight on at its own velocity."""
    t = k * GAP_US / 1e6
    xy = np.array([[6.0 * t, 0.0], [20.0, 20.0]])
    vel = np.array([[6.0, 0.0], [0.0, 0.0]])
    det = boxes_at(xy, vel, [0.0, 0.0], CAR)
    turn = xy[:, None, :] + np.stack([np.zeros_like(TIMES), 2.0 * TIMES], -1)[None]
    straight = xy[:, None, :] + TIMES[None, :, None] * vel[:, None, :]
    traj = np.stack([turn, straight], axis=1)  # (2 boxes, 2 modes, 4 steps, 2)
    return replace(det, traj=traj, traj_prob=np.array([[0.7, 0.3]] * 2), traj_times=TIMES)


def fed(comp, frames: int = 5):
    for k in range(frames):
        comp.update(stream(k), T0 + k * GAP_US)
    return comp


def test_chosen_follows_the_most_probable_mode_from_the_tracks_position(tot) -> None:
    comp, plain = fed(tot.TrajectoryOnTracks("chosen")), fed(KalmanCompensator())
    t_q = T0 + 4 * GAP_US + 900_000  # 0.9 s after the latest frame
    got, tracker = comp.predict(t_q), plain.predict(t_q)
    mover = np.argmax(np.abs(tracker.velocity[:, 0]))
    held = plain._out.state[mover, :2]  # the track's position at its data time
    turned = held + np.array([0.0, 1.8])  # the turn: 2 m/s in y for 0.9 s
    assert np.allclose(got.center[mover, :2], turned, atol=1e-6)
    assert abs(tracker.center[mover, 0] - (held[0] + 5.4)) < 0.5  # the tracker goes on in x
    parked = 1 - mover
    assert np.allclose(got.center[parked], tracker.center[parked])  # standing: held as is
    assert np.allclose(got.score, tracker.score)


def test_nearest_takes_the_mode_that_agrees_with_the_tracks_velocity(tot) -> None:
    comp, plain = fed(tot.TrajectoryOnTracks("nearest")), fed(KalmanCompensator())
    t_q = T0 + 4 * GAP_US + 900_000
    got, tracker = comp.predict(t_q), plain.predict(t_q)
    mover = np.argmax(np.abs(tracker.velocity[:, 0]))
    held = plain._out.state[mover, :2]
    assert np.allclose(got.center[mover, :2], held + np.array([5.4, 0.0]), atol=1e-6)  # straight on


def test_a_coasting_track_moves_from_its_data_time_not_from_its_detection(tot) -> None:
    comp = fed(tot.TrajectoryOnTracks("chosen"))
    parked_only = stream(5).select(np.array([1]))
    comp.update(parked_only, T0 + 5 * GAP_US)  # the mover is missed once: it coasts
    plain = fed(KalmanCompensator())
    plain.update(parked_only, T0 + 5 * GAP_US)
    t_q = T0 + 5 * GAP_US + 300_000
    got, tracker = comp.predict(t_q), plain.predict(t_q)
    mover = np.argmax(np.abs(tracker.velocity[:, 0]))
    held = plain._out.state[mover, :2]  # coasted to the latest data time by the tracker
    # along the turn from 0.556 s to 0.856 s after its detection: 2 m/s x 0.3 s in y
    assert np.allclose(got.center[mover, :2], held + np.array([0.0, 0.6]), atol=1e-6)


def test_bad_settings_raise(tot) -> None:
    with pytest.raises(ValueError):
        tot.TrajectoryOnTracks("best")
    with pytest.raises(ValueError):
        tot.TrajectoryOnTracks("nearest", horizon_s=0.0)
