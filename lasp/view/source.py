"""A run folder opened for viewing: its decoded log, its dataroot, its methods and scenes.

Everything is read from the run's durable log and the dataroot it names, as `lasp score`
does, so what is shown is what was scored; every way this can fail is a `ViewError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lasp.shared.data.errors import DatasetError
from lasp.shared.data.reader import Dataset
from lasp.shared.messages import Tick
from lasp.shared.scoring.deadlines import Deadlines, deadlines_of, queries_of
from lasp.shared.scoring.records import RunData, parse_records
from lasp.shared.scoring.runlog import RunLogError, iter_log
from lasp.shared.settings import GRACE_MS

from .errors import ViewError


@dataclass(frozen=True)
class RunSource:
    """What a view needs of a run: the log's messages, the schedule and the dataroot."""

    folder: Path
    run: RunData
    ds: Dataset
    queries: list[Tick]  # scene then time order, as scored
    deadlines: Deadlines
    grace_ms: float
    scene_names: dict[str, str]  # scene token -> name

    @property
    def methods(self) -> list[str]:
        return sorted(self.run.streams)

    @property
    def scenes(self) -> list[str]:
        """The played scene tokens, in query order."""
        return list(dict.fromkeys(q.scene for q in self.queries))

    def scene_name(self, token: str) -> str:
        return self.scene_names.get(token, token)


def open_run(folder: str | Path, data: str | Path | None = None) -> RunSource:
    """Read `folder/run.log` and open its dataroot (`data` overrides the one it names)."""
    folder = Path(folder)
    if folder.name == "run.log" and folder.is_file():
        folder = folder.parent
    log = folder / "run.log"
    if not folder.is_dir():
        raise ViewError(f"{folder}: no such run folder")
    if not log.is_file():
        raise ViewError(f"{folder}: no run.log here (not a run folder, or the scorer never ran)")
    try:
        run = parse_records(iter_log(log))
    except RunLogError as exc:
        raise ViewError(str(exc)) from None
    queries = queries_of(run)
    if not queries:
        raise ViewError(f"{log}: no ticks logged, nothing was played")
    root = data or run.meta.get("dataroot")
    if not root:
        raise ViewError(f"{log}: the log names no dataroot; pass --data DIR")
    if not Path(root).is_dir():
        where = "given" if data else "named by the run log"
        raise ViewError(f"dataroot {root} ({where}) is gone; pass --data DIR")
    try:
        ds = Dataset(root)
    except DatasetError as exc:
        raise ViewError(str(exc)) from None
    return RunSource(
        folder=folder,
        run=run,
        ds=ds,
        queries=queries,
        deadlines=deadlines_of(run),
        grace_ms=float(run.meta.get("grace_ms", GRACE_MS)),
        scene_names={s.token: s.name for s in ds.scenes},
    )


def pick_methods(src: RunSource, wanted: list[str] | None) -> list[str]:
    """The methods to show: all the run's by default; an unknown one is an error."""
    if not wanted:
        if not src.methods:
            raise ViewError(f"{src.folder}: no method answered in this run")
        return src.methods
    unknown = [m for m in wanted if m not in src.run.streams]
    if unknown:
        raise ViewError(f"unknown method {', '.join(unknown)} (the run has: "
                        f"{', '.join(src.methods) or 'none'})")
    return list(dict.fromkeys(wanted))


def pick_scene(src: RunSource, wanted: str | None) -> str | None:
    """The scene token named by `wanted` (a name or a token), None for every scene."""
    if wanted is None:
        return None
    for token in src.scenes:
        if wanted in (token, src.scene_name(token)):
            return token
    played = ", ".join(src.scene_name(t) for t in src.scenes)
    raise ViewError(f"scene {wanted} was not played in this run (played: {played})")
