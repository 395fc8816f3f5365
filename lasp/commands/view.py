"""`lasp view RUN`: a Rerun recording of a run (RUN/run.rrd), or with --video its BEV video.

Both show what was scored: each method's answer at each query time by the scorer's
deadline rule, against the scorer's ground truth. Problems (no run.log, an unknown
method or scene, a dataroot that is gone) are one line and exit 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="look at a run: Rerun recording or BEV video")
    p.add_argument("run", metavar="RUN", help="run folder (holding run.log)")
    p.add_argument("--method", action="append", default=None, metavar="M",
                   help="method to show (repeatable; default: every method of the run)")
    p.add_argument("--scene", default=None, metavar="S",
                   help="scene name or token (default: every scene; the video: the first)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="output file (default: RUN/run.rrd, with --video RUN/bev_<scene>.mp4)")
    p.add_argument("--video", action="store_true", help="write the BEV video instead")
    p.add_argument("--data", default=None, metavar="DIR",
                   help="dataroot (default: the one named by the run log)")
    p.add_argument("--min-score", type=float, default=0.3,
                   help="show boxes scoring at least this (default 0.3; all are scored)")
    p.add_argument("--range-m", type=float, default=40.0, help="BEV half width in metres")
    p.set_defaults(func=_view)


def _view(args: argparse.Namespace) -> int:
    from lasp.view.errors import ViewError

    try:
        out = _run(args)
    except ViewError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(out)
    return 0


def _run(args: argparse.Namespace) -> Path:
    from tqdm import tqdm

    from lasp.view.bev import BevLayout
    from lasp.view.errors import ViewError
    from lasp.view.recording import write_recording
    from lasp.view.report_link import link_views
    from lasp.view.scored import count_queries, query_states
    from lasp.view.source import open_run, pick_methods, pick_scene
    from lasp.view.video import query_fps, write_video

    if args.range_m <= 0:
        raise ViewError(f"--range-m must be > 0, got {args.range_m:g}")
    src = open_run(args.run, args.data)
    methods = pick_methods(src, args.method)
    scene = pick_scene(src, args.scene)
    if args.video and scene is None:
        scene = src.scenes[0]
    total = count_queries(src, scene)
    states = tqdm(query_states(src, methods, scene, args.min_score), total=total,
                  desc="video" if args.video else "recording", unit="query", disable=None)
    if args.video:
        out = Path(args.out) if args.out else src.folder / f"bev_{src.scene_name(scene)}.mp4"
        layout = BevLayout(len(methods), range_m=args.range_m)
        fps = query_fps([q for q in src.queries if q.scene == scene])
        write_video(states, out, methods, layout, fps)
    else:
        out = Path(args.out) if args.out else src.folder / "run.rrd"
        write_recording(states, out, methods, src.ds.channels, src.run.meta.get("run") or
                        src.folder.name)
    if out.resolve().parent == src.folder.resolve():  # a view kept with the run
        link_views(src.folder)
    return out
