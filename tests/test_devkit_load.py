"""The official nuscenes-devkit loads the synthetic world and reads it as our reader does."""

from __future__ import annotations

import json
import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pytest
from helpers.devkit import devkit_python

from lasp.shared.data.reader import Dataset

pytestmark = pytest.mark.slow

_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    from nuscenes.nuscenes import NuScenes
    nusc = NuScenes(version="v1.0-trainval", dataroot=sys.argv[1], verbose=False)
    sample = nusc.sample[5]
    cam = nusc.get("sample_data", sample["data"]["CAM_FRONT"])
    path, boxes, k = nusc.get_sample_data(cam["token"])
    vel = {a: nusc.box_velocity(a)[:2].tolist() for a in sample["anns"]}
    print(json.dumps({
        "scenes": len(nusc.scene), "samples": len(nusc.sample),
        "annotations": len(nusc.sample_annotation),
        "sample_token": sample["token"], "n_anns": len(sample["anns"]), "image": path,
        "intrinsic": np.asarray(k).tolist(), "velocity": vel,
        "categories": sorted({nusc.get("sample_annotation", a)["category_name"]
                              for a in sample["anns"]}),
    }))
""")


def test_devkit_loads_the_synthetic_world(synth_root: Path) -> None:
    python, why = devkit_python()
    if python is None:
        pytest.skip(f"nuscenes-devkit venv unavailable: {why}")
    res = subprocess.run(
        [str(python), "-c", _SCRIPT, str(synth_root)], capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    ds = Dataset(synth_root)
    assert out["scenes"] == len(ds.scenes)
    assert out["samples"] == len(ds.frames)
    assert out["annotations"] == len(ds.tracks.instance)
    assert Path(out["image"]).is_file()
    frame = next(f for f in ds.frames if f.sample_token == out["sample_token"])
    np.testing.assert_allclose(out["intrinsic"], frame.camera("CAM_FRONT").intrinsic)
    gt = ds.ground_truth(frame)
    assert out["n_anns"] == len(gt.boxes)
    # Our velocity rule is the devkit's box_velocity.
    tokens = ds.tracks.annotation_tokens
    rows = {tokens[i]: i for i in range(len(tokens))}
    for ann, v in out["velocity"].items():
        np.testing.assert_allclose(ds.tracks.velocity[rows[ann]], v, atol=1e-9)
    assert "vehicle.car" in out["categories"]
