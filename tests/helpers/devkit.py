"""A separate virtual environment with the official nuscenes-devkit, for agreement tests.

The devkit pins numpy < 2 while the project uses numpy 2, so it lives in its own
venv (default `<repo>/.cache/devkit-venv`, override with LASP_DEVKIT_VENV), built
once with pip and reused. `devkit_python()` returns its interpreter or None with
the reason (pip's error) so tests can skip with that reason.

This file is stdlib-only at import time: run by the devkit interpreter as a
script it is also the driver that scores results files with the devkit's own code
(`python tests/helpers/devkit.py detection GT PRED [EGO]` prints the metrics as JSON).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
DEFAULT_VENV = REPO / ".cache" / "devkit-venv"
DEVKIT_REQUIREMENT = "nuscenes-devkit"


def venv_dir() -> Path:
    return Path(os.environ.get("LASP_DEVKIT_VENV", DEFAULT_VENV))


def _venv_python(venv: Path) -> Path:
    return venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def _works(python: Path) -> bool:
    if not python.exists():
        return False
    probe = "import nuscenes.eval.detection.algo, nuscenes.nuscenes"
    return subprocess.run([str(python), "-c", probe], capture_output=True).returncode == 0


def devkit_python(build: bool = True, timeout: float = 900.0) -> tuple[Path | None, str]:
    """The devkit venv's python (building the venv if needed), or (None, why not)."""
    venv = venv_dir()
    python = _venv_python(venv)
    if _works(python):
        return python, "ok"
    if not build:
        return None, f"no working devkit venv at {venv}"
    import fcntl

    venv.parent.mkdir(parents=True, exist_ok=True)
    with open(venv.parent / (venv.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another test process may be building it
        if _works(python):
            return python, "ok"
        steps = [
            [sys.executable, "-m", "venv", "--clear", str(venv)],
            [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check",
             DEVKIT_REQUIREMENT],
        ]
        for cmd in steps:
            try:
                r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
            except (OSError, subprocess.TimeoutExpired) as e:
                return None, f"{' '.join(cmd[:3])}: {e}"
            if r.returncode != 0:
                lines = [ln for ln in (r.stderr or r.stdout).splitlines()
                         if ln.strip() and "is ignored: it is neither" not in ln]
                return None, f"{' '.join(cmd[:4])} failed: {' | '.join(lines[-5:])}"
    if not _works(python):
        return None, f"devkit installed in {venv} but `import nuscenes` fails"
    return python, "ok"


def run_devkit_detection(
    python: Path, gt_path: Path, pred_path: Path, ego_path: Path | None = None,
    timeout: float = 3600.0,
) -> dict:
    """Score two results files with the devkit; returns {'metrics', 'load_s', 'eval_s'}."""
    cmd = [str(python), str(Path(__file__).resolve()), "detection", str(gt_path), str(pred_path)]
    if ego_path is not None:
        cmd.append(str(ego_path))
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"devkit driver failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------
# Driver, executed by the devkit venv's interpreter.
# ----------------------------------------------------------------------------

class _FakeNuScenes:
    """Just enough of NuScenes for add_center_dist / filter_eval_boxes: ego positions, no racks."""

    def __init__(self, ego: dict[str, list[float]]):
        self.ego = ego

    def get(self, table: str, token: str) -> dict:
        if table == "sample":
            return {"data": {"LIDAR_TOP": token}, "anns": []}
        if table == "sample_data":
            return {"ego_pose_token": token}
        if table == "ego_pose":
            x, y = self.ego[token]
            return {"translation": [x, y, 0.0]}
        raise KeyError(table)


def _driver_detection(gt_path: str, pred_path: str, ego_path: str | None) -> dict:
    import time

    from nuscenes.eval.common.config import config_factory
    from nuscenes.eval.common.data_classes import EvalBoxes
    from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes, load_prediction
    from nuscenes.eval.detection.data_classes import DetectionBox
    from nuscenes.eval.detection.evaluate import DetectionEval

    cfg = config_factory("detection_cvpr_2019")
    t0 = time.perf_counter()
    pred_boxes, _ = load_prediction(pred_path, cfg.max_boxes_per_sample, DetectionBox)
    with open(gt_path) as f:
        gt_boxes = EvalBoxes.deserialize(json.load(f)["results"], DetectionBox)
    load_s = time.perf_counter() - t0

    t1 = time.perf_counter()
    ego = {t: [0.0, 0.0] for t in gt_boxes.sample_tokens}
    if ego_path:
        with open(ego_path) as f:
            ego.update(json.load(f))
    nusc = _FakeNuScenes(ego)
    if ego_path:
        pred_boxes = add_center_dist(nusc, pred_boxes)
        gt_boxes = add_center_dist(nusc, gt_boxes)
    pred_boxes = filter_eval_boxes(nusc, pred_boxes, cfg.class_range)
    gt_boxes = filter_eval_boxes(nusc, gt_boxes, cfg.class_range)
    filter_s = time.perf_counter() - t1

    # The devkit's own evaluate(), without its dataroot-bound constructor.
    evaluator = DetectionEval.__new__(DetectionEval)
    evaluator.gt_boxes, evaluator.pred_boxes = gt_boxes, pred_boxes
    evaluator.cfg, evaluator.verbose = cfg, False
    t2 = time.perf_counter()
    metrics, _ = evaluator.evaluate()
    eval_s = time.perf_counter() - t2
    return {"metrics": metrics.serialize(), "load_s": load_s, "filter_s": filter_s,
            "eval_s": eval_s}


if __name__ == "__main__":
    # Run as a script, this file's folder is sys.path[0]; its siblings (zenoh.py, ...) must
    # not shadow packages of the same name for the devkit's imports.
    _here = Path(__file__).resolve().parent
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]
    if len(sys.argv) >= 4 and sys.argv[1] == "detection":
        ego_file = sys.argv[4] if len(sys.argv) > 4 else None
        print(json.dumps(_driver_detection(sys.argv[2], sys.argv[3], ego_file)))
    else:
        py, why = devkit_python()
        print(py or why)
