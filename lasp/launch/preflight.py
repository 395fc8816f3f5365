"""A run's pre-flight: the values its services will be handed, checked before any starts.

`lasp bench` checks its own options as it parses them; the values a topology hands
its services also come from the compose file's defaults, `--env` and an experiment's
grid, so the launcher applies the same checks (lasp.shared.settings) to every
service's command line and LASP_* variables of the plan, and stops with one line
(exit 2) instead of a service failing later. It also reads a user's results file
for the replay detector: it must parse, and the played samples it lacks are
counted (they would be scored as empty detections) and reported, in
`<run>/preflight.json` and on the console.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path

from lasp.shared.settings import SETTINGS

from .compose import ComposeError, LocalService

log = logging.getLogger("lasp.bench")

# the checks the services' own parsers apply (one declaration: shared/settings.py)
OPTIONS: dict[str, Callable[[str], object]] = {
    s.flag: s.check for s in SETTINGS.values() if s.flag and s.check}
VARIABLES: dict[str, Callable[[str], object]] = {
    s.env: s.check for s in SETTINGS.values() if s.check}


class PreflightError(ComposeError):
    """A value the run would hand a service is out of range, or an input is unusable."""


def preflight(plan: list[LocalService], run_dir: Path) -> list[str]:
    """Check every service's values; the notes to show (results coverage). Raises
    PreflightError with a one-line reason for a value no service would accept."""
    for svc in plan:
        _check_values(svc)
    record: dict = {}
    notes: list[str] = []
    detector = next((s for s in plan if _serves(s, "detector")), None)
    replayer = next((s for s in plan if _serves(s, "replayer")), None)
    if detector is not None and replayer is not None:
        made = {_value(s, "--out") for s in plan if s.one_shot} - {None}
        record, notes = _inputs(detector, replayer, made)
    (run_dir / "preflight.json").write_text(json.dumps(record | {"notes": notes}, indent=1))
    for note in notes:
        log.warning("%s", note)
    return notes


def _check_values(svc: LocalService) -> None:
    for opt, check in OPTIONS.items():
        value = _option(svc.argv, opt)
        if value is not None:
            _apply(check, value, f"{svc.name}: {opt} {value}")
    for var, check in VARIABLES.items():
        if svc.env.get(var):
            _apply(check, svc.env[var], f"{svc.name}: {var}={svc.env[var]}")


def _apply(check: Callable[[str], object], value: str, where: str) -> None:
    try:
        check(value)
    except ValueError as exc:
        raise PreflightError(f"{where}: {exc}") from None


def _inputs(detector: LocalService, replayer: LocalService, made: set[str]
            ) -> tuple[dict, list[str]]:
    """The detector's own inputs: its checkpoint, or its results file and their coverage."""
    plugin = _value(detector, "--detector", "LASP_DETECTOR") or "lasp"
    if plugin == "lasp":
        ckpt = _value(detector, "--checkpoint", "LASP_CHECKPOINT")
        if ckpt and not Path(ckpt).is_file():
            raise PreflightError(f"{detector.name}: --checkpoint {ckpt}: no such file")
        return {}, []
    results = _value(detector, "--results", "LASP_RESULTS")
    if plugin != "replay" or not results or results in made:
        return {}, []  # a results file a one-shot writes covers the played samples by design
    from lasp.shared.metrics.results_io import ResultsFormatError, load_results

    try:
        tokens = set(load_results(results).tokens)
    except ResultsFormatError as exc:
        raise PreflightError(f"{detector.name}: --results: {exc}") from None
    played = _played(replayer)
    if played is None:
        return {"results": results}, []  # the replayer will say what is wrong with its data
    missing = [k for k in played if k not in tokens]
    record = {"results": results, "played_samples": len(played),
              "missing_samples": len(missing), "missing_first": missing[:5]}
    notes = [f"{results} has no results for {len(missing)} of the {len(played)} played "
             "samples (they are scored as empty detections)"] if missing else []
    return record, notes


def _played(replayer: LocalService) -> list[str] | None:
    """The result keys of every sweep the replayer will play (None: its data does not load)."""
    from lasp.shared.data.errors import DatasetError
    from lasp.shared.data.playback import result_key, scene_sweeps
    from lasp.shared.data.reader import Dataset

    data = _value(replayer, "--data", "LASP_DATA")
    scenes = _value(replayer, "--scenes")
    try:
        ds = Dataset(data, _value(replayer, "--version"),
                     split=None if scenes else _value(replayer, "--split", "LASP_SPLIT"),
                     scenes=scenes.split(",") if scenes else None)
        offset = float(_value(replayer, "--start-offset") or 0.0)
        most = int(_value(replayer, "--max-frames") or 0)
    except (DatasetError, OSError, TypeError, ValueError):
        return None
    return [result_key(f) for s in ds.scenes for f in scene_sweeps(s, offset, most)]


def _serves(svc: LocalService, what: str) -> bool:
    return _option(svc.argv, "serve") == what


def _value(svc: LocalService, opt: str, var: str | None = None) -> str | None:
    """An option's value on the service's command line, else its variable's."""
    got = _option(svc.argv, opt)
    return got if got is not None else (svc.env.get(var) or None if var else None)


def _option(argv: list[str], name: str) -> str | None:
    if name in argv and argv.index(name) + 1 < len(argv):
        return argv[argv.index(name) + 1]
    for a in argv:
        if a.startswith(name + "="):
            return a.split("=", 1)[1]
    return None
