"""The dataset reader: round trip on a generated world, interpolation, clear errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers.world import make_world

from lasp.shared.classes import CAMERAS, CLASS_INDEX
from lasp.shared.data.errors import DatasetError
from lasp.shared.data.reader import Dataset
from lasp.shared.geometry import quat_to_yaw, wrap_angle, yaw_to_quat
from lasp.shared.synth.rig import make_rig


def test_round_trip_frames_calibration_and_ground_truth(synth_root: Path) -> None:
    ds = Dataset(synth_root)
    assert [len(s.frames) for s in ds.scenes] == [24, 24]
    rig = {c.channel: c for c in make_rig(320, 180)}
    anns = json.loads((synth_root / "v1.0-trainval" / "sample_annotation.json").read_text())
    by_sample: dict[str, list[dict]] = {}
    for a in anns:
        by_sample.setdefault(a["sample_token"], []).append(a)
    for scene in ds.scenes:
        t = np.array([f.timestamp for f in scene.frames])
        assert np.all(np.abs(np.diff(t) - 1e6 / 12) <= 1)
        for frame in scene.frames:
            assert frame.is_key_frame
            assert [c.channel for c in frame.cameras] == list(CAMERAS)
            for cam in frame.cameras:
                assert cam.timestamp == frame.timestamp
                np.testing.assert_allclose(cam.intrinsic, rig[cam.channel].intrinsic)
                np.testing.assert_allclose(
                    cam.sensor_to_ego, rig[cam.channel].ego_from_cam, atol=1e-9
                )
            gt = ds.ground_truth(frame)
            rows = by_sample[frame.sample_token]
            assert len(gt.boxes) == len(rows) and not gt.interpolated
            order = np.lexsort(np.array([r["translation"] for r in rows]).T[::-1])
            mine = np.lexsort(gt.boxes.center.T[::-1])
            np.testing.assert_allclose(
                gt.boxes.center[mine], np.array([r["translation"] for r in rows])[order]
            )
            yaw = quat_to_yaw(np.array([r["rotation"] for r in rows]))[order]
            np.testing.assert_allclose(wrap_angle(gt.boxes.yaw[mine] - yaw), 0, atol=1e-9)
    assert ds.frames[0].cameras[0].load_image().shape == (180, 320, 3)


def test_future_trajectories_match_later_ground_truth(synth_root: Path) -> None:
    ds = Dataset(synth_root)
    scene = ds.scenes[0]
    frame = scene.frames[0]
    gt = ds.ground_truth(frame)
    xy, valid, steps = ds.future_trajectories(frame, gt.instance, horizon_s=1.5, step_s=0.5)
    assert xy.shape == (len(gt.instance), 3, 2) and steps.tolist() == [0.5, 1.0, 1.5]
    later = ds.ground_truth(scene.frames[12])  # 1.0 s later
    where = {int(i): k for k, i in enumerate(later.instance)}
    compared = 0
    for n, inst in enumerate(gt.instance):
        if valid[n, 1] and int(inst) in where:
            np.testing.assert_allclose(
                xy[n, 1], later.boxes.center[where[int(inst)], :2], atol=1e-6
            )
            compared += 1
    assert compared > 10


def test_nuscenes_keyframes_interpolate_close_to_the_exact_sweeps(tmp_path: Path) -> None:
    exact = Dataset(make_world(tmp_path / "all", scenes=1, duration=2.0, width=160, height=90))
    sparse = Dataset(
        make_world(tmp_path / "key", scenes=1, duration=2.0, width=160, height=90, keyframe_every=6)
    )
    frames = sparse.scenes[0].frames
    assert sum(f.is_key_frame for f in frames) == 4
    assert any(f.cameras[0].path.parent.parent.name == "sweeps" for f in frames)
    errors = []
    for frame in frames[1:18]:
        if frame.is_key_frame:
            continue
        approx = sparse.ground_truth(frame)
        truth = exact.ground_truth(exact.scenes[0].frames[frame.index])
        assert approx.interpolated and not truth.interpolated
        tok_truth = {exact.tracks.instance_tokens[i]: k for k, i in enumerate(truth.instance)}
        for k, i in enumerate(approx.instance):
            j = tok_truth[sparse.tracks.instance_tokens[i]]
            errors.append(np.linalg.norm(approx.boxes.center[k, :2] - truth.boxes.center[j, :2]))
    errors = np.asarray(errors)
    assert len(errors) > 100
    assert np.median(errors) < 0.05 and np.mean(errors) < 0.15


def _write_tables(root: Path, tables: dict[str, list[dict]]) -> None:
    (root / "v1.0-mini").mkdir(parents=True)
    for name, rows in tables.items():
        (root / "v1.0-mini" / f"{name}.json").write_text(json.dumps(rows))


def _two_keyframe_world(root: Path) -> Path:
    """One camera, key frames at 0 and 0.5 s with five sweeps between; one car moving
    from (0, 0) at yaw 0 to (5, 10) at yaw 90 deg; one pedestrian only in the first."""
    ts = [1_000_000 + k * 83_333 for k in range(6)] + [1_500_000]
    key = [True, False, False, False, False, False, True]
    samples = [
        {"token": "s0", "timestamp": ts[0], "scene_token": "sc", "prev": "", "next": "s1"},
        {"token": "s1", "timestamp": ts[-1], "scene_token": "sc", "prev": "s0", "next": ""},
    ]
    sd = []
    for k, t in enumerate(ts):
        sd.append(
            {
                "token": f"d{k}",
                "sample_token": "s0" if k < 3 else "s1",
                "ego_pose_token": f"e{k}",
                "calibrated_sensor_token": "cs",
                "timestamp": t,
                "is_key_frame": key[k],
                "filename": f"{'samples' if key[k] else 'sweeps'}/CAM_FRONT/{k}.jpg",
                "prev": f"d{k - 1}" if k else "",
                "next": f"d{k + 1}" if k < 6 else "",
                "fileformat": "jpg",
                "width": 16,
                "height": 16,
            }
        )
    q0, q90 = yaw_to_quat(0.0).tolist(), yaw_to_quat(np.pi / 2).tolist()
    anns = [
        {
            "token": "a0",
            "sample_token": "s0",
            "instance_token": "i0",
            "translation": [0, 0, 1],
            "size": [2, 4, 1.5],
            "rotation": q0,
            "attribute_tokens": ["at"],
            "prev": "",
            "next": "a1",
            "visibility_token": "4",
            "num_lidar_pts": 10,
            "num_radar_pts": 0,
        },
        {
            "token": "a1",
            "sample_token": "s1",
            "instance_token": "i0",
            "translation": [5, 10, 1],
            "size": [2, 4, 1.5],
            "rotation": q90,
            "attribute_tokens": ["at"],
            "prev": "a0",
            "next": "",
            "visibility_token": "4",
            "num_lidar_pts": 10,
            "num_radar_pts": 0,
        },
        {
            "token": "a2",
            "sample_token": "s0",
            "instance_token": "i1",
            "translation": [3, 3, 1],
            "size": [0.6, 0.6, 1.7],
            "rotation": q0,
            "attribute_tokens": [],
            "prev": "",
            "next": "",
            "visibility_token": "2",
            "num_lidar_pts": 3,
            "num_radar_pts": 0,
        },
    ]
    _write_tables(
        root,
        {
            "category": [
                {"token": "c0", "name": "vehicle.car"},
                {"token": "c1", "name": "human.pedestrian.adult"},
            ],
            "attribute": [{"token": "at", "name": "vehicle.moving"}],
            "visibility": [{"token": "4", "level": "v80-100"}, {"token": "2", "level": "v40-60"}],
            "instance": [
                {"token": "i0", "category_token": "c0"},
                {"token": "i1", "category_token": "c1"},
            ],
            "sensor": [{"token": "se", "channel": "CAM_FRONT", "modality": "camera"}],
            "calibrated_sensor": [
                {
                    "token": "cs",
                    "sensor_token": "se",
                    "translation": [1, 0, 1.5],
                    "rotation": [0.5, -0.5, 0.5, -0.5],
                    "camera_intrinsic": [[10, 0, 8], [0, 10, 8], [0, 0, 1]],
                }
            ],
            "ego_pose": [
                {
                    "token": f"e{k}",
                    "timestamp": t,
                    "rotation": [1, 0, 0, 0],
                    "translation": [k * 1.0, 0, 0],
                }
                for k, t in enumerate(ts)
            ],
            "log": [{"token": "l"}],
            "scene": [
                {"token": "sc", "name": "hand-built", "first_sample_token": "s0", "log_token": "l"}
            ],
            "sample": samples,
            "sample_data": sd,
            "sample_annotation": anns,
        },
    )
    return root


def test_interpolation_between_two_key_frames(tmp_path: Path) -> None:
    ds = Dataset(_two_keyframe_world(tmp_path), channels=("CAM_FRONT",))
    frames = ds.frames
    assert [f.is_key_frame for f in frames] == [True, False, False, False, False, False, True]
    first = ds.ground_truth(frames[0])
    assert len(first.boxes) == 2 and not first.interpolated
    mid = ds.ground_truth(frames[3])  # t = 0.25 s: half way
    assert mid.interpolated and len(mid.boxes) == 1  # the pedestrian has no second key frame
    u = (frames[3].timestamp - frames[0].timestamp) / 500_000
    np.testing.assert_allclose(mid.boxes.center[0], [5 * u, 10 * u, 1.0])
    np.testing.assert_allclose(mid.boxes.yaw[0], np.pi / 2 * u, atol=1e-9)  # slerp about z
    np.testing.assert_allclose(mid.boxes.velocity[0], [10.0, 20.0])  # devkit: (next - this) / dt
    assert mid.boxes.label[0] == CLASS_INDEX["car"]
    assert np.isnan(first.boxes.velocity[first.boxes.label == CLASS_INDEX["pedestrian"]]).all()
    np.testing.assert_allclose(frames[3].ego_to_global[:3, 3], [3, 0, 0])
    xy, valid, _ = ds.future_trajectories(frames[0], first.instance, horizon_s=0.5, step_s=0.25)
    car = int(np.flatnonzero(first.boxes.label == CLASS_INDEX["car"])[0])
    np.testing.assert_allclose(xy[car], [[2.5, 5.0], [5.0, 10.0]])
    assert valid[car].all() and not valid[1 - car].any()


@pytest.mark.parametrize(
    "break_it, message",
    [
        (lambda r: (r / "v1.0-mini" / "sample.json").unlink(), "sample.json: missing table"),
        (
            lambda r: (r / "v1.0-mini" / "ego_pose.json").write_text('[{"token": "e0",'),
            "ego_pose.json: broken JSON at line 1",
        ),
        (
            lambda r: (r / "v1.0-mini" / "instance.json").write_text('{"token": 1}'),
            "instance.json: expected a JSON list",
        ),
        (
            lambda r: (r / "v1.0-mini" / "sample_data.json").write_text(
                json.dumps([{"token": "d0"}])
            ),
            "sample_data.json: record 0",
        ),
        (
            lambda r: (r / "v1.0-mini" / "sample.json").write_text(
                json.dumps(
                    [
                        {
                            "token": "s0",
                            "timestamp": 1,
                            "scene_token": "sc",
                            "prev": "",
                            "next": "gone",
                        }
                    ]
                )
            ),
            "sample.json: no record with token 'gone'",
        ),
        (lambda r: shutil.rmtree(r / "v1.0-mini"), "no v1.0-* table folder"),
    ],
)
def test_broken_dataroot_errors_name_the_file(tmp_path: Path, break_it, message: str) -> None:
    root = _two_keyframe_world(tmp_path)
    break_it(root)
    with pytest.raises(DatasetError, match=message.replace("(", r"\(").replace("*", r"\*")):
        Dataset(root, channels=("CAM_FRONT",))


def test_missing_or_corrupt_image_names_the_file(tmp_path: Path) -> None:
    ds = Dataset(_two_keyframe_world(tmp_path), channels=("CAM_FRONT",))
    cam = ds.frames[0].cameras[0]
    with pytest.raises(DatasetError, match=r"samples/CAM_FRONT/0.jpg: cannot read image"):
        cam.load_image()
    cam.path.parent.mkdir(parents=True)
    cam.path.write_bytes(b"not a jpeg")
    with pytest.raises(DatasetError, match="not a decodable image"):
        cam.load_image()


def test_splits_select_scenes(synth_root: Path, tmp_path: Path) -> None:
    splits = json.loads((synth_root / "splits.json").read_text())
    assert [s.name for s in Dataset(synth_root, split="val").scenes] == splits["val"]
    with pytest.raises(DatasetError, match="no split 'test'"):
        Dataset(synth_root, split="test")
    with pytest.raises(DatasetError, match="no split file"):
        Dataset(_two_keyframe_world(tmp_path), split="train", channels=("CAM_FRONT",))


def _lasp(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "lasp.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_cli_synth_then_info(tmp_path: Path) -> None:
    out = tmp_path / "world"
    res = _lasp(
        "data",
        "synth",
        "--out",
        str(out),
        "--scenes",
        "1",
        "--duration",
        "1",
        "--width",
        "160",
        "--height",
        "90",
    )
    assert res.returncode == 0, res.stderr
    assert "wrote 1 scenes" in res.stdout
    again = _lasp("data", "synth", "--out", str(out), "--scenes", "1", "--duration", "1")
    assert again.returncode == 2 and "not empty" in again.stderr
    info = _lasp("data", "info", str(out), "--json", "--motion")
    assert info.returncode == 0, info.stderr
    desc = json.loads(info.stdout)
    assert desc["frames"] == 12 and desc["image_size"] == [160, 90]
    assert desc["cameras"] == list(CAMERAS)
    assert desc["annotations_per_class"]["car"] > 0
    assert desc["constant_velocity_error"]["horizons"]["0.5s"]["count"] > 0
    text = _lasp("data", "info", str(out))
    assert "scene-s0-0000" in text.stdout and "pedestrian" in text.stdout


def test_cli_info_on_a_broken_dataroot_is_one_clear_line(tmp_path: Path) -> None:
    root = _two_keyframe_world(tmp_path)
    (root / "v1.0-mini" / "scene.json").write_text("[")
    res = _lasp("data", "info", str(root))
    assert res.returncode == 2
    assert res.stderr.startswith("error: ") and "scene.json: broken JSON" in res.stderr
    assert "Traceback" not in res.stderr
