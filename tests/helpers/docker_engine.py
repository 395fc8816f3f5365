"""Whether a Docker engine answers, for the tests that run containers for real
(tests/test_container.py's check, shared with tests/test_swarm.py)."""

from __future__ import annotations

import shutil
import subprocess

import pytest


def engine_error() -> str | None:
    """Why no Docker engine is usable (None: `docker info` works)."""
    if shutil.which("docker") is None:
        return "no docker command"
    try:
        res = subprocess.run(["docker", "info", "--format", "{{.ServerVersion}}"],
                             capture_output=True, text=True, timeout=30)
    except subprocess.TimeoutExpired:
        return "docker info did not answer within 30 s"
    if res.returncode != 0:
        lines = (res.stderr or res.stdout).strip().splitlines()
        return lines[-1] if lines else f"docker info exited with code {res.returncode}"
    return None


def require_engine() -> None:
    """Skip the calling test, with the reason, when no Docker engine answers."""
    why = engine_error()
    if why is not None:
        pytest.skip(f"no Docker engine: {why}")
