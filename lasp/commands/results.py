"""`lasp results`: a stand-in detector's results file (`noisy-gt`), and the results pages.

`publish` records experiment folders in docs/results/ and rebuilds docs/results.md;
`render` rebuilds that page from the records alone; `bench-table` rebuilds the table
in bench/README.md from the benchmark scripts' records (bench/results/).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import error


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("results", help="make detection-results files; build the results pages")
    rsub = p.add_subparsers(dest="results_command", metavar="ACTION", required=True)
    n = rsub.add_parser(
        "noisy-gt",
        help="ground truth with detector-like noise, misses and "
        "false alarms (labelled as such; not a detector)",
    )
    n.add_argument("--data", required=True)
    n.add_argument("--out", required=True)
    n.add_argument("--seed", type=int, default=0)
    n.add_argument("--scenes", default=None, help="comma-separated scene names (default: all)")
    n.set_defaults(func=_noisy)
    pub = rsub.add_parser(
        "publish",
        help="record experiment folders in docs/results/ (their tables, plots, commands) and "
        "rebuild docs/results.md from every record there",
    )
    pub.add_argument("experiments", nargs="+", help="experiment folders (runs/experiments/NAME)")
    _page_args(pub)
    pub.set_defaults(func=_publish)
    ren = rsub.add_parser(
        "render",
        help="rebuild docs/results.md from docs/results/*.json alone (copies nothing)",
    )
    _page_args(ren)
    ren.add_argument("--check", action="store_true",
                     help="write nothing; exit 1 if the page is not what the records give")
    ren.set_defaults(func=_render)
    tab = rsub.add_parser(
        "bench-table",
        help="rebuild the benchmark table of bench/README.md from bench/results/*.json",
    )
    tab.add_argument("--records", default="bench/results",
                     help="the folder the scripts' --record wrote to")
    tab.add_argument("--readme", default="bench/README.md",
                     help="the file whose results markers hold the table")
    tab.add_argument("--check", action="store_true",
                     help="write nothing; exit 1 if the table is not what the records give")
    tab.set_defaults(func=_bench_table)
    _add_headline(rsub)


def _add_headline(sub: argparse._SubParsersAction) -> None:
    head = sub.add_parser(
        "headline", help="rebuild the README's headline table from the Table IV record")
    head.add_argument("--records", default="docs/results", help="the experiment records")
    head.add_argument("--readme", default="README.md",
                      help="the file whose headline markers hold the table")
    head.add_argument("--check", action="store_true",
                      help="write nothing; exit 1 if the table is not what the record gives")
    head.set_defaults(func=_headline)


def _page_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="docs/results.md", help="the page to write")
    p.add_argument("--reading", default="docs/results_reading.md",
                   help="a Markdown file of prose put after the tables (the reading); "
                   "'' for none")
    p.add_argument("--records", default=None,
                   help="the folder of experiment records (default: the page's name without "
                   ".md, docs/results/)")


def _page_paths(args: argparse.Namespace) -> tuple[Path, Path | None, Path]:
    from ..results.publish import default_records

    out = Path(args.out)
    return (out, Path(args.reading) if args.reading else None,
            Path(args.records) if args.records else default_records(out))


def _noisy(args: argparse.Namespace) -> int:
    from ..shared.data.errors import DatasetError
    from ..shared.detectors.noisy_gt import write_noisy_results

    try:
        meta = write_noisy_results(
            args.data,
            args.out,
            seed=args.seed,
            scenes=args.scenes.split(",") if args.scenes else None,
            progress=sys.stderr.isatty(),
        )
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"out": args.out, **meta}))
    return 0


def _publish(args: argparse.Namespace) -> int:
    from ..results.publish import PublishError, publish

    out, reading, records = _page_paths(args)
    try:
        written = publish([Path(e) for e in args.experiments], out, reading, records)
    except PublishError as exc:
        return error(str(exc))
    print(f"wrote {out} from {records}/ ({len(written)} files recorded there); commit both")
    return 0


def _render(args: argparse.Namespace) -> int:
    from ..results.publish import PublishError, render

    out, reading, records = _page_paths(args)
    try:
        text = render(records, out, reading)
    except PublishError as exc:
        return error(str(exc))
    return _write_or_check(out, text, args.check, "lasp results render")


def _headline(args: argparse.Namespace) -> int:
    from ..results.publish import PublishError, rendered_headline
    from ..results.records import RecordError

    readme = Path(args.readme)
    try:
        text = rendered_headline(readme, Path(args.records))
    except (PublishError, RecordError, OSError) as exc:
        return error(f"{readme}: {exc}")
    return _write_or_check(readme, text, args.check, "lasp results headline")


def _bench_table(args: argparse.Namespace) -> int:
    from ..results.records import RecordError, rendered_readme

    readme = Path(args.readme)
    try:
        text = rendered_readme(readme, Path(args.records))
    except (RecordError, OSError) as exc:
        return error(f"{readme}: {exc}")
    return _write_or_check(readme, text, args.check, "lasp results bench-table")


def _write_or_check(path: Path, text: str, check: bool, command: str) -> int:
    """Write the generated text, or (check) say whether the file already holds it."""
    if check:
        try:
            current = path.read_text()
        except OSError:
            current = None
        if current != text:
            print(f"{path} is stale: `{command}` rebuilds it", file=sys.stderr)
            return 1
        print(f"{path} is up to date")
        return 0
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    print(f"wrote {path}")
    return 0
