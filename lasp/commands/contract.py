"""`lasp contract`: the bus contract (topics, messages, delivery, who publishes and who
subscribes) as the Markdown table docs/architecture.md shows, from the code itself.

An outside client is written against this table; after a change of shared/contract.py,
paste the output into docs/architecture.md §4 (tests/test_contract.py fails until the
two agree).
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("contract", help="print the bus contract table (Markdown)",
                              description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.set_defaults(func=_contract)


def _contract(_: argparse.Namespace) -> int:
    from lasp.shared.contract import table_markdown

    print(table_markdown())
    return 0
