"""Each service's run() loop, driven by a fake node (tests/helpers/fake_node.py): scripted
events in, published messages out, no Zenoh and no processes, in seconds.

The services run their real loops on a real world: the replayer plays it, its frames
feed the detector worker (the stand-in detector, replay of noisy ground truth), its
detections and the replayer's ticks feed a compensator, and the scorer scores what
they sent. Each test asserts the property its service promises.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from helpers.fake_node import END, STOP, FakeNet, event, raw
from helpers.messages import T, make_boxes

from lasp.services import compensator, detector, replayer, router, scorer
from lasp.shared.bus.config import BusConfig
from lasp.shared.detectors.noisy_gt import write_noisy_results
from lasp.shared.detectors.worker import WorkerConfig
from lasp.shared.messages import Detections, Tick
from lasp.shared.metrics.results_io import load_results
from lasp.shared.node import NodeConfig
from lasp.shared.topics import Topics

RUN = "bench"
FRAMES = 3  # per scene


@pytest.fixture(scope="module")
def played(synth_root: Path) -> FakeNet:
    """The replayer's run over the test world: FRAMES frames per scene at rate 10."""
    net = FakeNet()
    cfg = replayer.Config(data=str(synth_root), rate=10.0, max_frames=FRAMES, lead=0.0,
                          scene_gap=0.0, nice=0, realtime_priority=0)
    assert replayer.run(cfg, net.node) == 0
    return net


def test_the_replayer_puts_each_frame_and_its_tick_at_its_data_times_wall_time(
        played: FakeNet) -> None:
    frames, ticks = played.sent("frames"), played.sent("ticks")
    (node,) = played.nodes
    epochs = node.clock_server.epochs
    assert len(epochs) == 2 and len(frames) == len(ticks) == 2 * FRAMES
    for k, (frame, tick) in enumerate(zip(frames, ticks, strict=True)):
        epoch = epochs[k // FRAMES]  # one epoch per scene, set before its first frame
        assert (tick.scene, tick.index, tick.t, tick.wall) == (
            frame.scene, frame.index, frame.t, frame.wall)
        assert frame.wall == epoch.wall(frame.t)  # w(t) of the scene's epoch, rate 10
        assert tick.last == (k % FRAMES == FRAMES - 1)  # the scene's last frame says so
    assert epochs[0].rate == 10.0 and epochs[1].w0 >= frames[FRAMES - 1].wall  # in turn
    assert node.finished["frames"] == 2 * FRAMES == node.finished["ticks"]
    assert played.sent("control")[-1].op == "end_of_stream"


@pytest.fixture(scope="module")
def results(synth_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("noisy") / "noisy_gt.json"
    write_noisy_results(str(synth_root), str(out), seed=0)
    return out


@pytest.fixture(scope="module")
def detected(played: FakeNet, results: Path) -> FakeNet:
    """The detector worker (the stand-in: replay of noisy ground truth) on played frames."""
    frames = played.sent("frames")
    net = FakeNet(script=[event("frames", f, arrival_us=f.wall + 500) for f in frames] + [END])
    cfg = detector.Config(worker=WorkerConfig(detector="replay", results=str(results),
                                              isolation="thread"), profile="none")
    assert detector.run(cfg, net.node) == 0
    return net


def test_the_detector_answers_each_frame_with_its_samples_results(
        played: FakeNet, detected: FakeNet, results: Path) -> None:
    frames, dets = played.sent("frames"), detected.sent("detections")
    loaded = load_results(results)
    stored = dict(zip(loaded.tokens, loaded.boxes, strict=True))
    assert len(dets) == len(frames)
    for frame, det in zip(frames, dets, strict=True):
        assert (det.scene, det.index, det.t0, det.w_frame) == (
            frame.scene, frame.index, frame.t, frame.wall)
        assert det.w_recv == frame.wall + 500  # the arrival it was handed
        assert det.w_recv <= det.w_start <= det.w_end
        want = stored[frame.sample_token]
        np.testing.assert_allclose(det.boxes.center, want.center)
    assert [d.seq for d in dets] == sorted({d.seq for d in dets})
    assert detected.published[0].key == Topics(RUN).detections("detector-0")


def _detections(worker: str, boxes, t0: int = T) -> Detections:
    return Detections(worker=worker, seq=0, detector="test", scene="scene-1", index=0, t0=t0,
                      w_frame=1, w_recv=2, w_start=3, w_end=4, boxes=boxes)


def test_the_compensator_answers_each_tick_with_boxes_moved_to_its_time() -> None:
    """constant-velocity: every query answered at once, each box moved by v * (t_q - t0);
    a query before any detection gets no boxes; another worker's detections are not its."""
    boxes = make_boxes(4)
    other = make_boxes(2, seed=9)
    ticks = [Tick(scene="scene-1", index=i, t=T + i * 500_000, wall=10 + i) for i in range(3)]
    net = FakeNet(script=[
        event("ticks", ticks[0]),
        event("detections", _detections("w0", boxes)),
        event("detections", _detections("w1", other)),  # not followed: ignored
        event("ticks", ticks[1]), event("ticks", ticks[2]), END])
    cfg = compensator.Config(method="constant-velocity", worker="w0")
    assert compensator.run(cfg, net.node) == 0
    answers = net.sent("stream")
    assert [(a.index, a.t) for a in answers] == [(t.index, t.t) for t in ticks]
    assert len(answers[0].boxes) == 0
    for tick, ans in zip(ticks[1:], answers[1:], strict=True):
        dt = (tick.t - T) / 1e6
        np.testing.assert_allclose(ans.boxes.center[:, :2],
                                   boxes.center[:, :2] + boxes.velocity * dt, atol=1e-5)
        assert ans.t0 == T and ans.worker == "w0"
    assert net.published[0].key == Topics(RUN).stream("constant-velocity")
    assert net.nodes[0].finished is not None


def test_an_unknown_method_is_refused_before_any_node_starts() -> None:
    net = FakeNet()
    assert compensator.run(compensator.Config(method="nosuch"), net.node) == 2
    assert not net.nodes


def test_the_scorer_scores_what_arrived_in_time_and_counts_a_malformed_message(
        synth_root: Path, played: FakeNet, detected: FakeNet, tmp_path: Path) -> None:
    """Answers that arrive by w(t_q) + grace are scored as answered (their arrival is the
    scripted time, not when the test ran); a payload that is no message is a drop counted
    under `malformed` of its topic, not a result and not a crash."""
    topics = Topics(RUN)
    ticks = [p for p in played.published if p.family == "ticks"]
    dets = [p for p in detected.published if p.family == "detections"]
    # zero-hold answers each tick from the detections of its frame, as a compensator would
    zero = FakeNet(script=[e for d, t in zip(dets, ticks, strict=True)
                           for e in (event("detections", d.message), event("ticks", t.message))]
                   + [END])
    assert compensator.run(compensator.Config(method="zero-hold"), zero.node) == 0
    answers = [p for p in zero.published if p.family == "stream"]
    wall = {(t.message.scene, t.message.index): t.message.wall for t in ticks}
    script = [raw("ticks", p.key, p.payload, p.message.wall) for p in ticks]
    script += [raw("detections", p.key, p.payload, p.message.w_end) for p in dets]
    script += [raw("stream", p.key, p.payload, wall[p.message.scene, p.message.index] + 1000)
               for p in answers]  # 1 ms after each query: in time
    script.insert(2, raw("stream", topics.stream("zero-hold"), b"\x93not a message"))
    ends = [p for net in (played, detected, zero) for p in net.published
            if p.family == "control"]
    script += [raw("control", ends[0].key, ends[0].payload), END]  # the replayer's first
    script += [raw("control", p.key, p.payload) for p in ends[1:]]  # then the others'
    net = FakeNet(script=script, alive=frozenset({"detector-0", "compensator-zero-hold"}))
    out = tmp_path / "run"
    cfg = scorer.Config(data=str(synth_root), out=str(out), live_every=0.0,
                        finish_timeout=1.0)
    assert scorer.run(cfg, net.node) == 0  # complete: everyone alive finished
    report = json.loads((out / "report.json").read_text())
    assert report["malformed"] == {"stream": 1}
    zh = report["methods"]["zero-hold"]
    assert (zh["answered"], zh["late"], zh["unanswered"]) == (len(ticks), 0, 0)


def test_the_router_serves_in_router_mode_on_its_endpoints_until_told_to_stop() -> None:
    net = FakeNet(script=[STOP, "never reached"])
    assert router.run(router.Config(), net.node) == 0
    (node,) = net.nodes
    assert node.config.bus.mode == "router"
    assert node.config.bus.listen == (router.DEFAULT_LISTEN,)
    assert net.script == ["never reached"]  # it ended at the stop
    mine = NodeConfig(bus=BusConfig(listen=("tcp/127.0.0.1:1",)))
    net = FakeNet(script=[STOP])
    router.run(router.Config(listen=["tcp/127.0.0.1:2"], name="router-edge", node=mine),
               net.node)
    assert net.nodes[0].config.bus.listen == ("tcp/127.0.0.1:2",)  # --listen wins
    assert net.nodes[0].name == "router-edge"
