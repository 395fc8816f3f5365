"""Links from the run's report.md to what `lasp view` wrote beside it.

The report is written by the scorer, which does not draw videos (report writing stays
fast); `lasp view` adds a last section naming the views present, replacing the one it
added before, so running it twice leaves one section. A re-score rewrites report.md
without it; the next `lasp view` adds it again.
"""

from __future__ import annotations

from pathlib import Path

HEADING = "## Look at the run"


def link_views(folder: Path) -> bool:
    """Add or refresh the section in `folder/report.md`; False if there is no report."""
    report = folder / "report.md"
    if not report.is_file():
        return False
    lines = _section(folder)
    text = report.read_text()
    head = text.split(f"\n{HEADING}\n", 1)[0].rstrip("\n")
    report.write_text(head + ("\n\n" + "\n".join(lines) + "\n" if lines else "\n"))
    return True


def _section(folder: Path) -> list[str]:
    items = []
    if (folder / "run.rrd").is_file():
        items.append("- [run.rrd](run.rrd): the Rerun recording (`rerun run.rrd`)")
    items += [f"- [{v.name}]({v.name}): bird's-eye view, ground truth vs each method"
              for v in sorted(folder.glob("bev_*.mp4"))]
    return [HEADING, "", *items] if items else []
