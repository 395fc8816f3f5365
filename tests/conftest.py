"""Shared fixtures."""

from pathlib import Path

import pytest
from helpers.world import make_world

from lasp.shared.data.reader import Dataset


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 2-second scenes with instance-id masks, every sweep annotated."""
    return make_world(tmp_path_factory.mktemp("synth"), write_ids=True)


@pytest.fixture(scope="session")
def model_world(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    """One 1-second scene at 160x90: enough frames for the model's clip and stream tests."""
    root = make_world(tmp_path_factory.mktemp("model_world"), scenes=1, duration=1.0,
                      width=160, height=90)
    return Dataset(root)
