"""The services' logic classes, driven directly (no bus): what each one counts and answers."""

from __future__ import annotations

import numpy as np
from helpers.messages import T, det, make_boxes, tick

from lasp.shared import messages as m
from lasp.shared.boxes import Boxes
from lasp.shared.compensation.answerer import Answerer
from lasp.shared.compensation.registry import make_compensator
from lasp.shared.data.playback import PlaybackLog
from lasp.shared.detectors.worker import FrameAccount, profile_of
from lasp.shared.telemetry import Telemetry


def _det(seq: int, t0: int, scene: str = "scene-1", boxes: Boxes | None = None) -> m.Detections:
    d = det(seq, boxes)
    return m.Detections(**{**{f: getattr(d, f) for f in (
        "worker", "seq", "detector", "index", "w_frame", "w_recv", "w_start", "w_end",
        "boxes")}, "scene": scene, "t0": t0})


def test_answerer_resets_on_a_new_scene_and_counts_every_refusal() -> None:
    ans = Answerer("zero-hold", make_compensator("zero-hold"), Telemetry("t"))
    boxes = make_boxes(3)
    ans.on_detections(_det(0, T, boxes=boxes))  # no tick yet: no scene playing
    assert ans.dropped["other_scene"] == 1
    first = ans.on_tick(tick(0))
    assert len(first.boxes) == 0 and not first.has_source
    ans.on_detections(_det(1, T + 100_000, boxes=boxes))
    out = ans.on_tick(tick(1))
    assert len(out.boxes) == 3 and out.t0 == T + 100_000 and out.seq == 1
    ans.on_detections(_det(2, T, boxes=boxes))  # older than the state
    assert ans.dropped["older"] == 1 and ans.on_tick(tick(2)).seq == 1
    other = m.Tick(scene="scene-2", index=0, t=T + 10**7, wall=tick(0).wall)
    fresh = ans.on_tick(other)  # a new scene: state forgotten
    assert len(fresh.boxes) == 0 and not fresh.has_source
    assert ans.counts() == {"ticks": 4, "taken": 1, "dropped_other_scene": 1,
                            "dropped_older": 1, "dropped_invalid": 0}


def test_answerer_refuses_invalid_detections_and_keeps_its_state() -> None:
    ans = Answerer("kalman", make_compensator("kalman"), Telemetry("t"))
    ans.on_tick(tick(0))
    ans.on_detections(_det(0, T, boxes=make_boxes(2)))
    bad = _det(1, T + 100_000, boxes=make_boxes(2))
    object.__setattr__(bad.boxes, "label", np.array([0, 99]))  # past the message's checks
    ans.on_detections(bad)
    assert ans.dropped["invalid"] == 1 and ans.taken == 1
    assert ans.on_tick(tick(1)).seq == 0


def test_frame_account_counts_frames_never_seen_per_scene() -> None:
    acc = FrameAccount()
    assert acc.take("s1", 0) is True and acc.skipped_now == 0
    assert acc.take("s1", 1) is False and acc.skipped_now == 0
    assert acc.take("s1", 4) is False and acc.skipped_now == 2
    assert acc.take("s2", 3) is True and acc.skipped_now == 3  # the first three of s2
    assert acc.dropped == 5


def test_profile_none_turns_padding_off() -> None:
    assert profile_of("none") is None and profile_of("") is None and profile_of(None) is None
    assert profile_of("orin").name == "orin"


def test_playback_log_counts_jitter_and_period() -> None:
    log = PlaybackLog(rate=1.0)
    t = T + np.arange(10) * 83_333
    for i, ti in enumerate(t):
        log.record(due=int(ti - T), late=i % 3, t=int(ti), scene_index=0)
    counts = log.counts(scenes=1)
    assert counts["frames"] == counts["ticks"] == 10 and counts["scenes"] == 1
    assert counts["jitter_max_us"] == 2
    assert abs(counts["period_ratio_ppm"] - 1_000_000) < 100


def test_a_trackers_answerer_exports_how_many_tracks_it_holds() -> None:
    tm = Telemetry("t")
    ans = Answerer("kalman", make_compensator("kalman"), tm)
    ans.on_tick(tick(0))
    ans.on_detections(_det(1, T + 100_000, boxes=make_boxes(3)))
    assert ans.comp.num_tracks == 3  # one (tentative) track per box
    assert tm.value("lasp_compensator_tracks") == 3
    plain = Telemetry("z")
    Answerer("zero-hold", make_compensator("zero-hold"), plain)
    assert plain.value("lasp_compensator_tracks") is None  # no tracker, no gauge
