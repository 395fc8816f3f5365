"""lasp.client, the bring-your-own-detector client: boxes conversion, frames, and a real run."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers.reports import compensator_rows
from helpers.world import make_world
from helpers.zenoh import free_port, wait_for

from lasp.client import BoxesError, ClientFrame, DetectorClient, as_boxes
from lasp.launch.compose import REPO, ComposeError, load_compose, local_plan, without_detector
from lasp.launch.launcher import BenchConfig, BenchResult, run_bench
from lasp.shared.boxes import Boxes
from lasp.shared.compensation.registry import METHODS
from lasp.shared.data.reader import Dataset
from lasp.shared.detectors.noisy_gt import NoisyGroundTruth
from lasp.shared.messages import Frame
from lasp.shared.metrics import DetectionConfig
from lasp.shared.scoring.detection import detection_metrics
from lasp.shared.scoring.ground_truth import GroundTruthCache
from lasp.shared.scoring.records import parse_records
from lasp.shared.scoring.runlog import iter_log

EXAMPLE = REPO / "examples" / "noisy_gt_client.py"


def _dict(n: int = 3, **over) -> dict:
    d = {
        "center": np.arange(n * 3, dtype=float).reshape(n, 3),
        "size": np.ones((n, 3)),
        "yaw": np.zeros(n),
        "velocity": np.zeros((n, 2)),
        "label": np.arange(n),
        "score": np.full(n, 0.5),
    }
    d.update(over)
    return {k: v for k, v in d.items() if v is not None}


# -- boxes ----------------------------------------------------------------------------------


def test_a_plain_dict_becomes_boxes() -> None:
    b = as_boxes(_dict(3))
    assert isinstance(b, Boxes) and len(b) == 3
    assert b.label.dtype == np.int64 and b.center.dtype == np.float64
    assert list(b.attribute) == [-1, -1, -1]  # optional: no attribute
    named = as_boxes(_dict(2, label=None, name=["car", "pedestrian"], velocity=None,
                           attribute=["vehicle.moving", "pedestrian.standing"]))
    assert named.class_names() == ["car", "pedestrian"]
    assert named.velocity.tolist() == [[0.0, 0.0], [0.0, 0.0]]  # optional: standing still
    lists = as_boxes({"center": [[1, 2, 3]], "size": [[2, 4, 1.5]], "yaw": [0.1],
                      "label": ["truck"], "score": [0.9]})
    assert lists.class_names() == ["truck"]
    empty = as_boxes({"center": [], "size": [], "yaw": [], "label": [], "score": []})
    assert len(empty) == 0 and empty.center.shape == (0, 3)
    traj = as_boxes(_dict(2, traj=np.zeros((2, 3, 4, 2)), traj_prob=np.full((2, 3), 1 / 3),
                          traj_times=np.array([0.5, 1.0, 1.5, 2.0])))
    assert traj.traj.shape == (2, 3, 4, 2)
    same = Boxes.empty()
    assert as_boxes(same) is same  # Boxes pass through (checked)


@pytest.mark.parametrize(
    ("boxes", "message"),
    [
        (_dict(3, center=np.zeros((3, 2))),
         r"boxes\['center'\] has shape \(3, 2\); expected \(N, 3\)"),
        (_dict(3, yaw=np.zeros(4)),
         r"boxes\['yaw'\] has shape \(4,\); expected \(N,\) with N = 3 boxes"),
        (_dict(3, size=np.ones((3, 1, 3))), r"boxes\['size'\] has shape \(3, 1, 3\)"),
        (_dict(3, label=np.arange(2)), r"boxes\['label'\] has shape \(2,\); expected \(N,\)"),
        (_dict(3, score=None), r"missing score"),
        (_dict(3, label=None), r"missing label \(or name\)"),
        (_dict(3, colour=np.zeros(3)), r"unknown key\(s\) \['colour'\]"),
        (_dict(2, label=None, name=["car", "spaceship"]), r"\['spaceship'\] not a detection class"),
        (_dict(3, name=["car"] * 3), r"as label or as name, not both"),
        (_dict(3, label=np.array([0.0, 1.0, 2.0])), r"must be detection class indices"),
        (_dict(3, label=np.array([0, 1, 10])), r"boxes.label: outside \[0, 10\)"),
        (_dict(3, score=np.array([0.5, 1.5, 0.5])), r"boxes.score: outside \[0, 1\]"),
        (_dict(3, center=np.full((3, 3), np.nan)), r"boxes.center: contains NaN"),
        (_dict(3, yaw=["a", "b", "c"]), r"boxes\['yaw'\] is not numeric"),
        (_dict(2, traj=np.zeros((2, 3, 4, 2))), r"trajectories need all of traj, traj_prob"),
        (_dict(2, traj=np.zeros((2, 3, 4)), traj_prob=np.ones((2, 3)) / 3,
               traj_times=np.arange(1.0, 5.0)), r"boxes\['traj'\] has 3 dimensions, expected 4"),
        ([1, 2, 3], r"Boxes or a dict of arrays, got list"),
    ],
)
def test_malformed_boxes_are_refused_with_the_reason(boxes: object, message: str) -> None:
    with pytest.raises(BoxesError, match=message):
        as_boxes(boxes)


# -- frames and the client without a bus ------------------------------------------------------


def test_a_frame_decodes_its_images_only_when_asked() -> None:
    img = np.zeros((9, 16, 3), np.uint8)
    img[:, :, 2] = 255  # red in BGR
    jpeg = cv2.imencode(".jpg", img)[1].tobytes()
    pose = np.eye(4)
    pose[:3, 3] = [10.0, 20.0, 0.0]
    msg = Frame(run="r", scene="s", index=4, t=2_000, wall=5_000, channels=("A", "B"),
                jpegs=(jpeg, jpeg), cam_t=np.array([1_990, 2_000], np.int64),
                intrinsic=np.stack([np.eye(3)] * 2), sensor_to_ego=np.stack([np.eye(4)] * 2),
                ego_to_global=np.stack([np.eye(4), pose]))
    frame = ClientFrame(msg, received_us=6_000, taken_us=6_100, new_scene=True,
                        dropped_before=4, client=None)  # type: ignore[arg-type]
    assert (frame.scene, frame.index, frame.t, frame.wall) == ("s", 4, 2_000, 5_000)
    cam = frame.cameras[1]
    assert "image" not in vars(cam)  # nothing decoded yet
    assert frame.images[1].shape == (9, 16, 3) and frame.images[1][..., 2].min() > 200
    assert cam.image is frame.cameras[1].image  # decoded once
    assert frame.intrinsics.shape == (2, 3, 3) and frame.sensor_to_ego.shape == (2, 4, 4)
    assert frame.ego_pose[0, 3] == 10.0  # the camera at the frame's data time


def test_the_client_refuses_bad_names_and_closed_use() -> None:
    with pytest.raises(ValueError, match="name 'my detector' is not a name"):
        DetectorClient(name="my detector")
    client = DetectorClient(run="r", name="d")
    with pytest.raises(RuntimeError, match="not open"):
        next(client.frames())


# -- the topology without its detector ---------------------------------------------------------


def test_the_topology_without_its_detector_waits_for_the_external_one(tmp_path: Path) -> None:
    doc = load_compose(REPO / "docker-compose.yml", {"LASP_RUNS_HOST": str(tmp_path)})
    plan = {s.name: s for s in local_plan(without_detector(doc, "mine"), REPO)}
    assert "detector" not in plan and "inputs" not in plan  # its one-shot goes with it
    replayer = plan["replayer"]
    waits = replayer.argv[replayer.argv.index("--wait-for") + 1].split(",")
    assert "mine" in waits and "detector-0" not in waits and "scorer" in waits
    assert "detector" not in replayer.depends_on
    assert "detector" in load_compose(REPO / "docker-compose.yml", {})["services"]  # a copy
    with pytest.raises(ComposeError, match="is not a name"):
        without_detector(doc, "a/b")
    with pytest.raises(ComposeError, match="is a service of the topology"):
        without_detector(doc, "scorer")


# -- end to end -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 6-second scenes; the val one (72 sweeps) is played."""
    return make_world(tmp_path_factory.mktemp("client-world"), scenes=2, duration=6.0,
                      width=160, height=90, split_val=0.5)


@pytest.mark.slow
def test_an_external_client_is_scored_like_the_worker(world: Path, tmp_path: Path) -> None:
    port, run, name = free_port(), "byod", "noisy-client"
    cfg = BenchConfig(data=world, runs=tmp_path / "runs", run=run, timeout_s=240,
                      env={"LASP_ROUTER_PORT": str(port)}, external_detector=name)
    box: dict = {}
    bench = threading.Thread(target=lambda: box.setdefault("result", run_bench(cfg)),
                             daemon=True)
    bench.start()
    pids = tmp_path / "runs" / run / "pids.json"
    # every service started (the router listening): the replayer now waits for the client
    assert wait_for(lambda: pids.is_file() and "replayer" in pids.read_text(), 120)
    out = tmp_path / "client.log"
    with out.open("w") as log:
        client = subprocess.run(
            [sys.executable, str(EXAMPLE), "--run", run, "--connect", f"tcp/127.0.0.1:{port}",
             "--data", str(world), "--name", name, "--latency-ms", "120"],
            stdout=log, stderr=subprocess.STDOUT, timeout=240,
        )
    bench.join(240)
    text = out.read_text()
    assert client.returncode == 0, text  # it ended by itself after the end of stream
    result: BenchResult = box["result"]
    report = result.report
    assert report is not None, result.problems()
    assert result.problems() == [], result.problems()
    assert report["outcome"]["status"] == "complete"
    assert "detector" not in result.exit_codes  # the built-in worker never ran
    assert list(report["workers"]) == [name] and list(report["offline"]) == [name]
    assert "noisy ground truth" in report["detector"] and "lasp.client" in report["detector"]
    worker = report["workers"][name]
    ends = {c["sender"]: c["counts"] for c in report["controls"] if c["op"] == "end_of_stream"}
    assert ends[name]["processed"] == worker["frames_processed"] > 0
    assert ends[name]["processed"] + ends[name]["dropped"] <= ends["replayer"]["frames"]
    assert f"{ends[name]['processed']} frames answered" in text
    methods = compensator_rows(report["methods"])
    assert set(methods) == set(METHODS)  # every registered method, started by compose
    for m in methods.values():
        assert m["online"]["mAP"] > 0  # every method answered from its detections
        assert m["offline"]["mAP"] > 0.3  # the noisy ground truth, scored at its frames' times
    _check_scored_like_a_worker(world, result.run_dir / "run.log", report, name)
    print({k: (round(v["online"]["mAP"], 3), round(v["offline"]["mAP"], 3))
           for k, v in methods.items()}, worker["drop_rate"], worker["processing_ms"]["p50"])


TRUE_METRICS = ("mAP", "NDS", "mATE", "mASE", "mAOE", "mAVE", "mAAE")


def _check_scored_like_a_worker(world: Path, log: Path, report: dict, name: str) -> None:
    """What a built-in worker's detections get, the client's got: they reached the run log
    as the client made them, they are scored offline at their own frames' times, and every
    compensator answered from them.

    The reference is a hand computation on the same frames: the example's noise model is
    deterministic by seed and by the sequence of frames taken, so the detections and their
    offline metrics are recomputed exactly (the same numbers through the same arithmetic:
    no tolerance beyond float rounding is justified)."""
    run = parse_records(iter_log(log))
    sent = sorted((d for _, d in run.detections if d.worker == name), key=lambda d: d.seq)
    assert [d.seq for d in sent] == list(range(len(sent))) and sent, "a detection was lost"
    ds = Dataset(world)
    noisy = NoisyGroundTruth(ds, seed=0)  # the example's default seed, its frames in order
    want = []
    for d in sent:
        gt = noisy.detect(ds.frame_at(d.scene, d.t0))
        want.append(as_boxes({"center": gt.center, "size": gt.size, "yaw": gt.yaw,
                              "velocity": gt.velocity, "name": gt.class_names(),
                              "score": gt.score}))
    for d, w in zip(sent, want, strict=True):
        for key in ("center", "size", "yaw", "velocity", "label", "score", "attribute"):
            np.testing.assert_array_equal(getattr(d.boxes, key), getattr(w, key),
                                          err_msg=f"seq {d.seq}: {key}")
    offline = detection_metrics(GroundTruthCache(ds), [(d.scene, d.t0) for d in sent], want,
                                DetectionConfig(class_names=report["classes"]))
    for key in TRUE_METRICS:
        assert report["offline"][name][key] == pytest.approx(offline[key], abs=1e-9), key
    assert report["offline"][name]["samples"] == offline["samples"] == len(sent)
    by_seq = {d.seq: d for d in sent}
    for method in METHODS:
        answers = [s for _, s in run.streams[method] if s.seq >= 0]
        assert len(answers) > len(run.ticks) // 2, method  # most ticks answered from it
        for s in answers:
            assert s.worker == name and s.t0 == by_seq[s.seq].t0, (method, s.seq)
    for _, s in run.streams["zero-hold"]:  # the baseline serves the detections untouched
        if s.seq >= 0:
            np.testing.assert_array_equal(s.boxes.center, by_seq[s.seq].boxes.center)

