"""The synthetic world: deterministic by seed, drawn consistently with its annotations."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers.world import make_world

from lasp.shared.classes import CAMERAS, CLASS_INDEX
from lasp.shared.data.reader import Dataset
from lasp.shared.geometry import box_corners, invert_pose
from lasp.shared.synth.generate import SynthConfig
from lasp.shared.synth.population import populate
from lasp.shared.synth.render import ObjectModel, Renderer
from lasp.shared.synth.rig import make_rig
from lasp.shared.synth.roads import generate_network, paint_ground
from lasp.shared.synth.tables import token
from lasp.shared.synth.traffic import simulate


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != "synth.json"
    }


def test_same_seed_gives_identical_files_and_another_seed_does_not(tmp_path: Path) -> None:
    a = _digest(make_world(tmp_path / "a", scenes=1, duration=1.0, seed=11))
    b = _digest(make_world(tmp_path / "b", scenes=1, duration=1.0, seed=11, workers=1))
    c = _digest(make_world(tmp_path / "c", scenes=1, duration=1.0, seed=12))
    assert a == b
    assert len(a) > 6 * 12
    assert a["v1.0-trainval/sample_annotation.json"] != c["v1.0-trainval/sample_annotation.json"]
    assert a.keys() != c.keys() or a != c


def test_all_tables_images_and_split_written(synth_root: Path) -> None:
    tables = {p.stem for p in (synth_root / "v1.0-trainval").glob("*.json")}
    assert {
        "scene",
        "log",
        "sample",
        "sample_data",
        "ego_pose",
        "calibrated_sensor",
        "sensor",
        "sample_annotation",
        "instance",
        "category",
        "attribute",
        "visibility",
        "map",
    } <= tables
    splits = json.loads((synth_root / "splits.json").read_text())
    assert len(splits["train"]) == 1 and len(splits["val"]) == 1
    for ch in CAMERAS:
        assert len(list((synth_root / "samples" / ch).glob("*.jpg"))) == 2 * 24
    maps = json.loads((synth_root / "v1.0-trainval" / "map.json").read_text())
    assert all((synth_root / m["filename"]).is_file() for m in maps)


def _frame_pose(sim, f: int) -> np.ndarray:
    pose = np.eye(4)
    c, s = np.cos(sim.ego_yaw[f]), np.sin(sim.ego_yaw[f])
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:2, 3] = sim.ego_pos[f]
    return pose


def _hull_mask(corners_px: np.ndarray, shape: tuple[int, int], grow: int) -> np.ndarray:
    mask = np.zeros(shape, np.uint8)
    hull = cv2.convexHull(np.round(corners_px * 16).astype(np.int32))
    cv2.fillConvexPoly(mask, hull, 1, cv2.LINE_8, 4)
    if grow:
        mask = cv2.dilate(mask, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8))
    return mask.astype(bool)


@pytest.fixture(scope="module")
def scene_state():
    rng = np.random.default_rng([5, 0])
    net = generate_network(rng)
    ground = paint_ground(rng, net)
    sim = simulate(populate(rng, net, 2.0), 24, 12.0)
    cams = make_rig(320, 180)
    model = ObjectModel.build(sim.classes, sim.style, np.zeros(len(sim.classes), bool))
    return sim, Renderer(cams, ground, model), Renderer(cams, ground, ObjectModel.build([], [], []))


def test_drawn_pixels_lie_inside_the_projected_annotation_box(scene_state) -> None:
    sim, renderer, _ = scene_state
    checked = 0
    for f in (0, 12, 23):
        pose = _frame_pose(sim, f)
        center = np.concatenate([sim.pos[:, f], sim.size[:, 2:3] / 2], 1)
        _, ids, _solo = renderer.render(pose, center, sim.size, sim.yaw[:, f], with_ids=True)
        corners = box_corners(center, sim.size, sim.yaw[:, f])  # (N, 8, 3)
        for cam, idimg in zip(renderer.cams, ids, strict=True):
            cam_from_global = invert_pose(pose @ cam.ego_from_cam)
            pts = corners @ cam_from_global[:3, :3].T + cam_from_global[:3, 3]
            for i in np.unique(idimg[idimg > 0]) - 1:
                if (pts[i, :, 2] < 0.5).any():
                    continue  # box reaches behind the camera: its hull is not its image
                uv = pts[i] @ cam.intrinsic.T
                uv = uv[:, :2] / uv[:, 2:3]
                drawn = idimg == i + 1
                hull = _hull_mask(uv, idimg.shape, grow=1)
                assert not (drawn & ~hull).any(), (
                    f"agent {i} drawn outside its box in {cam.channel}"
                )
                checked += 1
    assert checked > 50


def test_objects_change_the_image_only_where_they_are_drawn(scene_state) -> None:
    sim, renderer, empty = scene_state
    f = 6
    pose = _frame_pose(sim, f)
    center = np.concatenate([sim.pos[:, f], sim.size[:, 2:3] / 2], 1)
    images, ids, _ = renderer.render(pose, center, sim.size, sim.yaw[:, f], with_ids=True)
    backgrounds, _, _ = empty.render(pose, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
    total_object_px = 0
    for img, bg, idimg in zip(images, backgrounds, ids, strict=True):
        objects = cv2.dilate((idimg > 0).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        diff = np.abs(img.astype(int) - bg.astype(int)).sum(-1)
        assert (diff[~objects] == 0).all()  # nothing drawn where no object is
        inner = cv2.erode((idimg > 0).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        if inner.sum() > 20:
            assert np.mean(diff[inner] > 0) > 0.9
        total_object_px += int(inner.sum())
    assert total_object_px > 500


def test_written_images_and_tables_agree(synth_root: Path) -> None:
    """Project the tables' boxes with the tables' calibration and poses onto the written masks."""
    ds = Dataset(synth_root)
    seed = 3
    checked = 0
    for _scene_k, scene in enumerate(ds.scenes):
        inst_index = {t: i for i, t in enumerate(ds.tracks.instance_tokens)}
        for frame in scene.frames[::6]:
            gt = ds.ground_truth(frame)
            corners = box_corners(gt.boxes.center, gt.boxes.size, gt.boxes.yaw)
            for cam in frame.cameras:
                mask_path = synth_root / "ids" / cam.channel / (cam.path.stem + ".png")
                idimg = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
                image = cam.load_image()
                assert image.shape[:2] == idimg.shape
                cam_from_global = invert_pose(cam.ego_to_global @ cam.sensor_to_ego)
                pts = corners @ cam_from_global[:3, :3].T + cam_from_global[:3, 3]
                for agent in np.unique(idimg[idimg > 0]) - 1:
                    tok = token(seed, "instance", scene.name, int(agent))
                    rows = np.flatnonzero(gt.instance == inst_index[tok])
                    assert len(rows) == 1, "a drawn agent is annotated"
                    r = rows[0]
                    if (pts[r, :, 2] < 0.5).any():
                        continue
                    uv = pts[r] @ cam.intrinsic.T
                    uv = uv[:, :2] / uv[:, 2:3]
                    drawn = idimg == agent + 1
                    assert not (drawn & ~_hull_mask(uv, idimg.shape, grow=1)).any()
                    checked += 1
    assert checked > 30


def test_annotations_cover_classes_attributes_and_motion(synth_root: Path) -> None:
    ds = Dataset(synth_root)
    tr = ds.tracks
    labels = set(tr.label.tolist())
    for cls in ("car", "pedestrian"):
        assert CLASS_INDEX[cls] in labels
    speed = np.linalg.norm(tr.velocity, axis=1)
    assert np.nanmax(speed) > 5.0  # vehicles drive
    assert np.nanmean(speed < 0.1) > 0.1  # parked and standing ones exist
    assert set(np.unique(tr.visibility)) <= {1, 2, 3, 4}


def test_bad_configuration_is_refused() -> None:
    with pytest.raises(ValueError, match="--scenes"):
        SynthConfig(out="x", scenes=0).validate()
    with pytest.raises(ValueError, match="--width"):
        SynthConfig(out="x", width=4).validate()


def test_the_curve_look_ahead_is_scipys_forward_minimum_filter() -> None:
    from scipy.ndimage import minimum_filter1d

    from lasp.shared.synth.traffic import min_ahead

    rng = np.random.default_rng(3)
    for n, size in ((1, 70), (50, 70), (200, 70), (71, 7), (10, 1)):
        x = rng.normal(size=n)
        ref = minimum_filter1d(x, size=size, origin=-(size // 2), mode="nearest")
        assert np.array_equal(min_ahead(x, size), ref)
