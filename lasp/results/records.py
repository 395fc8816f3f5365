"""Result records: one dated JSON per benchmark, and the bench/README.md table made from them.

A benchmark script run with `--record DIR` writes `DIR/<name>.json`: what it measured,
the target it is held to (each bound as a number and as the sentence it comes from),
and where it came from (UTC date, machine, commit and whether the tree was dirty, the
command). `lasp results bench-table` rebuilds the table between the markers of
bench/README.md from bench/results/*.json, so no figure there is copied by hand, and
tests/test_results_pages.py fails when the committed table is not what the records give.
"""

from __future__ import annotations

import json
import math
import operator
import re
import shlex
import sys
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path

from lasp.launch.provenance import REPO, git_state, machine

BENCH_RESULTS = REPO / "bench" / "results"
BENCH_README = REPO / "bench" / "README.md"
BEGIN, END = "<!-- results: begin -->", "<!-- results: end -->"
OPS: dict[str, tuple[Callable[[float, float], bool], str]] = {
    "<": (operator.lt, "<"), "<=": (operator.le, "≤"),
    ">": (operator.gt, ">"), ">=": (operator.ge, "≥"),
}
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


class RecordError(ValueError):
    """A record cannot be written or read as one (the message says which and why)."""


def bound(op: str, value: float, text: str) -> dict:
    """One target: `measured <op> value`, with the sentence of the docstring it states."""
    if op not in OPS:
        raise RecordError(f"a bound's op is one of {list(OPS)}, got {op!r}")
    return {"op": op, "value": float(value), "text": text}


def flatten(measured: Mapping, prefix: str = "") -> dict[str, object]:
    """Nested figures as one level, keys joined by '.', in their order (as the table shows)."""
    out: dict[str, object] = {}
    for key, value in measured.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _plain(x: object) -> object:
    """JSON-ready: numpy scalars as Python numbers, NaN and infinities as null."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if hasattr(x, "item") and callable(x.item):  # a numpy scalar
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_record(kind: str, name: str, measured: dict, target: dict | None, command: str,
                 out_dir: Path) -> Path:
    """`out_dir/<name>.json`: the figures beside their target, with date, machine, commit.

    `target` maps a (flattened) key of `measured` to a :func:`bound`; a key it names must
    be measured, so a bound cannot silently go unchecked.
    """
    if not _NAME.fullmatch(name):
        raise RecordError(f"{name!r}: a record's name is a file name (letters, digits, _.-)")
    measured, target = _plain(measured), _plain(target)
    figures = flatten(measured)
    for key, b in (target or {}).items():
        if key not in figures:
            raise RecordError(f"{name}: the target names {key!r}, which is not measured")
        if not isinstance(b, Mapping) or b.get("op") not in OPS or "value" not in b:
            raise RecordError(f"{name}: the target of {key!r} is not a bound (op, value, text)")
    commit, dirty = git_state()
    record = {
        "kind": kind,
        "name": name,
        "date": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "machine": machine(),
        "commit": commit,
        "dirty": dirty,
        "command": command,
        "measured": measured,
        "target": target,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.json"
    path.write_text(json.dumps(record, indent=1, ensure_ascii=False, allow_nan=False) + "\n")
    return path


def script_command(argv: list[str] | None = None) -> str:
    """The command line a script ran with, its path relative to the checkout where it is in it."""
    argv = list(sys.argv if argv is None else argv)
    if argv:
        script = Path(argv[0]).resolve()
        if script.is_relative_to(REPO):
            argv[0] = str(script.relative_to(REPO))
    return shlex.join([".venv/bin/python", *argv])


def write_bench_record(name: str, measured: dict, target: dict | None,
                       out_dir: str | Path) -> Path:
    """A bench script's record with the command line it ran with; says on stderr where it is."""
    path = write_record("bench", name, measured, target, script_command(), Path(out_dir))
    print(f"record: {path} (`lasp results bench-table` puts it in bench/README.md)",
          file=sys.stderr)
    return path


def read_json_folder(folder: Path, required: set[str], what: str,
                     error: type[ValueError]) -> list[dict]:
    """Every JSON object in `folder` by file name, each holding the `required` keys; none if
    the folder does not exist. A file that is not one raises `error` naming it."""
    records = []
    for path in sorted(folder.glob("*.json")):
        try:
            rec = json.loads(path.read_text())
        except (OSError, ValueError) as exc:  # JSONDecodeError, UnicodeDecodeError
            raise error(f"{path}: not {what} ({exc})") from None
        except RecursionError:  # nested deeper than the parser's stack
            raise error(f"{path}: not {what} (nested too deep)") from None
        if not isinstance(rec, dict) or not required <= set(rec):
            raise error(f"{path}: not {what} (no {', '.join(sorted(required))})")
        records.append(rec)
    return records


def load_records(folder: Path) -> list[dict]:
    """Every bench record in `folder`, by file name (the table's order), each checked to
    hold what the table reads (:func:`check_record`)."""
    recs = read_json_folder(folder, {"name", "measured", "date"}, "a result record",
                            RecordError)
    for rec, path in zip(recs, sorted(folder.glob("*.json")), strict=True):
        check_record(rec, path)
    return recs


def check_record(rec: Mapping, path: Path | str) -> None:
    """A record the table can be made from: figures in a mapping, each bound an op and a
    number, provenance as text. Found by the fuzzer (tests/test_fuzz.py): a bound without
    its op or value, or a command that is a number, ended in a KeyError or TypeError."""
    def bad(why: str) -> RecordError:
        return RecordError(f"{path}: not a result record ({why})")

    if not isinstance(rec["name"], str) or not isinstance(rec["measured"], Mapping):
        raise bad("its name is text and its figures a mapping")
    for key in ("commit", "command", "machine"):
        if rec.get(key) is not None and not isinstance(rec[key], str):
            raise bad(f"{key} is text")
    target = rec.get("target")
    if target is None:
        return
    if not isinstance(target, Mapping):
        raise bad("its target maps figures to bounds")
    for key, b in target.items():
        value = b.get("value") if isinstance(b, Mapping) else None
        if not (isinstance(b, Mapping) and isinstance(b.get("op"), str) and b["op"] in OPS
                and isinstance(value, int | float) and not isinstance(value, bool)
                and math.isfinite(value) and isinstance(b.get("text", ""), str)):
            raise bad(f"the target of {key!r} is not a bound (op, value, text)")


def _num(x: object) -> str:
    """A figure for a cell: 4 significant digits, a dash for a missing one."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def verdict(value: object, b: Mapping) -> str:
    """'met', 'missed', or a dash where the figure is not a number."""
    if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
        return "—"
    return "met" if OPS[b["op"]][0](float(value), float(b["value"])) else "missed"


def _where(rec: Mapping) -> str:
    commit = (rec.get("commit") or "?")[:10]
    return (f"`{rec['name']}`: {rec['date']}, {rec.get('machine', '?')}, commit `{commit}`"
            + (" (with uncommitted changes)" if rec.get("dirty") else "")
            + f"; `{_cell(rec.get('command') or '?')}`")


def bench_table(records: list[dict], folder: str = "bench/results") -> str:
    """The benchmark table: one row per figure, its bound and whether it held; then where
    each record came from. With no records, the command that makes one."""
    if not records:
        return (f"No benchmark records yet. A script run with `--record {folder}` writes "
                f"one (e.g. `.venv/bin/python bench/bench_model.py --record {folder}`); "
                "then `lasp results bench-table` rebuilds this table from them.")
    lines = ["| benchmark | figure | measured | target | |", "|---|---|---|---|---|"]
    for rec in records:
        target = rec.get("target") or {}
        first = True
        for key, value in flatten(rec["measured"]).items():
            b = target.get(key)
            goal = f"{OPS[b['op']][1]} {_num(b['value'])}: {b.get('text', '')}" if b else ""
            head = f"`{rec['name']}`" if first else ""
            lines.append(f"| {head} | {_cell(key)} | {_cell(_num(value))} | {_cell(goal)} | "
                         f"{verdict(value, b) if b else ''} |")
            first = False
    lines += ["", f"Records (`{folder}/NAME.json`):", ""]
    lines += [f"- {_where(rec)}" for rec in records]
    return "\n".join(lines)


def between(text: str, begin: str = BEGIN, end: str = END) -> str:
    """What lies between the markers (without them), so a test can compare it."""
    try:
        start = text.index(begin) + len(begin)
        stop = text.index(end, start)
    except ValueError:
        raise RecordError(f"the markers {begin} ... {end} are not both there") from None
    return text[start:stop]


def replace_between(text: str, body: str, begin: str = BEGIN, end: str = END) -> str:
    """`text` with what lies between the markers replaced by `body` on lines of its own."""
    old = between(text, begin, end)
    start = text.index(begin) + len(begin)
    return text[:start] + f"\n{body.strip()}\n" + text[start + len(old):]


def rendered_readme(readme: Path, records_dir: Path) -> str:
    """bench/README.md as it should be: its table rebuilt from the records."""
    where = records_dir.resolve()
    folder = where.relative_to(REPO).as_posix() if where.is_relative_to(REPO) else str(where)
    return replace_between(readme.read_text(), bench_table(load_records(records_dir), folder))
