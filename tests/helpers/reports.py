"""Checks on a scored run's report that several end-to-end tests share."""

from __future__ import annotations


def assert_every_tick_answered(report: dict) -> None:
    """Every method sent an answer for every query, and a query went unanswered only
    because its answer came after the deadline (a loaded host), never because one was
    skipped."""
    for method, e in report["methods"].items():
        assert e["missing"] == 0, (method, e["missing"], report["queries"])
        assert e["unanswered"] <= e["late"], (method, e["unanswered"], e["late"])


def compensator_rows(methods: dict) -> dict:
    """The rows of real compensators: analysis-only rows (the headroom oracle, which reads
    ground truth and is no process) left out."""
    return {m: e for m, e in methods.items() if not e.get("analysis_only")}
