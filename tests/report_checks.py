"""Checks on a scored run's report that several end-to-end tests share."""

from __future__ import annotations


def assert_every_tick_answered(report: dict) -> None:
    """Every method sent an answer for every query, and a query went unanswered only
    because its answer came after the deadline (a loaded host), never because one was
    skipped."""
    for method, e in report["methods"].items():
        assert e["missing"] == 0, (method, e["missing"], report["queries"])
        assert e["unanswered"] <= e["late"], (method, e["unanswered"], e["late"])
