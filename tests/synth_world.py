"""Small generated worlds shared by the data tests (generated once per test session)."""

from __future__ import annotations

from pathlib import Path

from lasp.shared.synth.generate import SynthConfig, generate


def make_world(root: Path, **overrides) -> Path:
    cfg = {
        "out": str(root),
        "scenes": 2,
        "seed": 3,
        "duration": 2.0,
        "width": 320,
        "height": 180,
        "split_val": 0.5,
        "workers": 2,
    }
    cfg.update(overrides)
    generate(SynthConfig(**cfg), progress=False)
    return root
