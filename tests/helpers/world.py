"""Small generated worlds and fixed latency profiles shared by the tests."""

from __future__ import annotations

import json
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


def fixed_profile(path: Path, ms: float) -> Path:
    """A latency profile that always draws `ms` (sigma 0), written to `path`."""
    path.write_text(
        json.dumps(
            {"name": f"fixed{ms:g}", "median_ms": ms, "sigma": 0.0, "min_ms": ms, "max_ms": ms}
        )
    )
    return path
