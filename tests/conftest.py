"""Shared fixtures."""

from pathlib import Path

import pytest
from synth_world import make_world


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 2-second scenes with instance-id masks, every sweep annotated."""
    return make_world(tmp_path_factory.mktemp("synth"), write_ids=True)
