"""The Rerun recording of a run: cameras, GT and scored boxes in 3D, per-method scalars.

One timeline of query times (`query_time`, the data time, plus `query`, its index), so
scrubbing it shows at each query the six camera images of that sweep, the scored
ground truth and each method's scored answer. The images are the dataroot's JPEGs
logged as they are (the viewer decodes them), since the scorer does not log frames.
Rerun is imported here only, so the rest of `lasp` runs without it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from lasp.shared.boxes import Boxes
from lasp.shared.classes import DETECTION_CLASSES
from lasp.shared.geometry import matrix_to_quat

from .boxes3d import half_sizes, quaternions_xyzw
from .colours import GT_RGB, method_rgb
from .errors import ViewError
from .scored import QueryState

TIMELINE = "query_time"
EGO_HALF_SIZE = (2.4, 1.0, 0.8)  # metres, a car around the ego origin


def _rerun() -> ModuleType:
    """The rerun module, imported late on purpose (a heavy, optional dependency)."""
    try:
        import rerun as rr
    except ImportError:
        raise ViewError("rerun-sdk is not installed: pip install 'rerun-sdk==0.41.0' "
                        "(or ./dev, which installs the dev extra)") from None
    return rr


def write_recording(states: Iterable[QueryState], path: Path, methods: list[str],
                    cameras: tuple[str, ...], run_name: str) -> int:
    """Write the recording to `path`; the number of query times logged."""
    rr = _rerun()
    rec = rr.RecordingStream("lasp-stream", recording_id=run_name)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec.save(path, default_blueprint=_blueprint(rr, methods, cameras))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    n = 0
    try:
        for i, st in enumerate(states):
            rec.set_time("query", sequence=i)
            rec.set_time(TIMELINE, timestamp=np.datetime64(int(st.tick.t), "us"))
            _log_state(rr, rec, st, methods)
            n += 1
    finally:
        rec.flush()
        rec.disconnect()
    return n


def _log_state(rr: ModuleType, rec: Any, st: QueryState, methods: list[str]) -> None:
    pose = st.ego_to_global
    q = matrix_to_quat(pose[:3, :3])  # w, x, y, z
    rec.log("world/ego", rr.Transform3D(translation=pose[:3, 3],
                                        quaternion=rr.Quaternion(xyzw=[*q[1:], q[0]])),
            rr.Boxes3D(half_sizes=[EGO_HALF_SIZE], colors=[(220, 220, 220)]))
    rec.log("world/gt", _boxes3d(rr, st.gt, GT_RGB))
    for cam in st.frame.cameras:
        rec.log(f"cameras/{cam.channel}",
                rr.EncodedImage(contents=cam.jpeg_bytes(), media_type="image/jpeg"))
    rec.log("metrics/gt/boxes", rr.Scalars(float(len(st.gt))))
    for k, m in enumerate(methods):
        a = st.answers[m]
        rec.log(f"world/{m}", _boxes3d(rr, a.boxes, method_rgb(k)))
        values = {"age_ms": a.age_ms, "boxes": float(len(a.boxes)),
                  "matched": float(a.matched), "latency_ms": a.latency_ms}
        for key, v in values.items():
            if not math.isnan(v):  # no answer / no source: a gap in the plot, not a zero
                rec.log(f"metrics/{m}/{key}", rr.Scalars(v))


def _boxes3d(rr: ModuleType, boxes: Boxes, rgb: tuple[int, int, int]) -> Any:
    labels = [f"{DETECTION_CLASSES[c]} {s:.2f}" for c, s in zip(boxes.label, boxes.score,
                                                                 strict=True)]
    return rr.Boxes3D(centers=boxes.center, half_sizes=half_sizes(boxes),
                      quaternions=quaternions_xyzw(boxes.yaw), colors=[rgb] * len(boxes),
                      labels=labels, show_labels=False)


def _blueprint(rr: ModuleType, methods: list[str], cameras: tuple[str, ...]) -> Any:
    """3D around the ego, the six cameras, one plot per scalar with every method."""
    rrb = rr.blueprint
    plots = [rrb.TimeSeriesView(name=key, origin="/metrics",
                                contents=[f"+ /metrics/{m}/{key}" for m in methods]
                                + (["+ /metrics/gt/boxes"] if key == "boxes" else []))
             for key in ("age_ms", "latency_ms", "boxes", "matched")]
    cams = [rrb.Spatial2DView(name=c, origin=f"/cameras/{c}") for c in cameras]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(name="world (ego-centred)", origin="/world/ego",
                                           contents="/world/**"),
                         rrb.Tabs(*plots), row_shares=[3, 2]),
            rrb.Grid(*cams, grid_columns=2),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
