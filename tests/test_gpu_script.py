"""deploy/train/gpu.sh runs end to end with nothing but torch, numpy, msgpack and opencv.

The GPU machine it is written for has no package access, so the test blocks every
other third-party package the project uses (an import of scipy, tqdm, zenoh,
prometheus_client, matplotlib or yaml raises) and runs the same script on the CPU,
for a one-scene world and two steps at batch 1.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
BLOCKED = ("scipy", "tqdm", "zenoh", "prometheus_client", "matplotlib", "yaml")


@pytest.mark.slow
def test_gpu_script_trains_two_steps_without_the_optional_packages(tmp_path: Path) -> None:
    block = tmp_path / "block"
    block.mkdir()
    for name in BLOCKED:
        (block / f"{name}.py").write_text(f"raise ImportError('{name} is not on the GPU box')\n")
    env = os.environ | {
        "PYTHON": sys.executable, "PYTHONPATH": str(block), "TMPDIR": str(tmp_path),
        "LASP_GPU_SCENES": "1", "LASP_GPU_DURATION": "4", "LASP_GPU_STEPS": "2",
        "LASP_GPU_BATCH": "1",
        # the config's bf16 autocast is emulated, 9x slower, on a CPU without bf16 units
        "LASP_GPU_PRECISION": "fp32",
    }
    out = tmp_path / "out"
    run = subprocess.run(["bash", str(REPO / "deploy/train/gpu.sh"), str(out)], env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "GPU: none (training on CPU)" in run.stdout or torch.cuda.is_available()
    log = [json.loads(line) for line in (out / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2]
    assert all(len(r["gaps"]) == 1 for r in log)  # batch 1, as asked
    config = json.loads((out / "train_config.json").read_text())
    assert config["device"] == "auto" and config["steps"] == 2
    assert config["precision"] == "fp32"
    payload = torch.load(out / "model.pt", weights_only=True)
    assert payload["extra"]["step"] == 2
    assert all(v.dtype != torch.float32 for v in payload["state_dict"].values()
               if v.is_floating_point())  # float16, the file to ship
    assert not list(tmp_path.glob("lasp-gpu.*"))  # its scratch world is removed
