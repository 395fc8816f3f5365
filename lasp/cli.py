"""The `lasp` command line.

Each module in `lasp.commands` adds its own subcommand through `register(subparsers)`,
so commands are added without editing this file.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from . import commands
from .launch.orphans import die_with_launcher


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lasp", description="LASP-Stream: latency-aware 3D streaming perception benchmark"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    die_with_launcher()  # started by `lasp bench`: end with it (lasp/launch/orphans.py)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
