"""A stand-in detector's results: ground truth with calibrated noise, misses and false alarms.

It lets the streaming benchmark run before a trained model exists, and is always
labelled as such (meta `source`). Noise grows with distance and occlusion as a
camera detector's does; deterministic by seed.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..boxes import Boxes
from ..classes import DETECTION_CLASSES
from ..data.frames import Frame
from ..data.reader import Dataset
from ..geometry import wrap_angle
from ..metrics.results_io import write_results


@dataclass(frozen=True)
class NoiseModel:
    centre_sigma_m: float = 0.15  # at the ego; grows by centre_sigma_per_m per metre
    centre_sigma_per_m: float = 0.012
    size_sigma: float = 0.05  # relative
    yaw_sigma_rad: float = 0.08
    yaw_flip_rate: float = 0.03
    velocity_sigma: float = 0.35  # m/s
    miss_rate: float = 0.08  # at full visibility, near
    false_alarms_per_frame: float = 3.0
    max_range_m: float = 55.0
    # A camera detector's errors persist over frames (the same occlusion, the same depth
    # ambiguity): centre errors follow an AR(1) per instance with this frame-to-frame
    # correlation, so a tracker cannot simply average them away.
    frame_correlation: float = 0.9


def noisy_detections(
    gt: Boxes,
    visibility: np.ndarray,
    ego_xy: np.ndarray,
    rng: np.random.Generator,
    noise: NoiseModel,
    unit_error: np.ndarray | None = None,
) -> Boxes:
    """One frame's detections from its ground truth; `unit_error` (N, 3) are the boxes'
    standard-normal centre errors (fresh draws if not given)."""
    n = len(gt)
    dist = np.linalg.norm(gt.center[:, :2] - ego_xy, axis=1)
    vis = np.clip(visibility, 1, 4)
    p_miss = noise.miss_rate + (4 - vis) * 0.12 + np.clip(dist - 30, 0, None) * 0.01
    keep = (rng.random(n) > p_miss) & (dist < noise.max_range_m)
    sigma = noise.centre_sigma_m + noise.centre_sigma_per_m * dist
    unit = rng.normal(0, 1, (n, 3)) if unit_error is None else unit_error
    centre = gt.center + unit * sigma[:, None] * np.array([1.0, 1.0, 0.3])
    size = gt.size * np.exp(rng.normal(0, noise.size_sigma, (n, 3)))
    yaw = gt.yaw + rng.normal(0, noise.yaw_sigma_rad, n)
    yaw = wrap_angle(np.where(rng.random(n) < noise.yaw_flip_rate, yaw + np.pi, yaw))
    vel = np.nan_to_num(gt.velocity) + rng.normal(0, noise.velocity_sigma, (n, 2))
    quality = np.exp(-0.5 * (sigma / 0.6) ** 2) * (0.55 + 0.1 * vis)
    score = np.clip(quality + rng.normal(0, 0.08, n), 0.05, 0.99)
    attr = gt.attribute.copy()
    det = Boxes(centre, size, yaw, vel, gt.label.copy(), score, attr).select(keep)
    m = rng.poisson(noise.false_alarms_per_frame)
    if m == 0:
        return det
    ang, rad = rng.uniform(-np.pi, np.pi, m), rng.uniform(3, noise.max_range_m, m)
    label = rng.integers(0, len(DETECTION_CLASSES), m)
    fa = Boxes(
        center=np.stack(
            [ego_xy[0] + rad * np.cos(ang), ego_xy[1] + rad * np.sin(ang), np.ones(m)], 1
        ),
        size=np.tile([1.9, 4.5, 1.7], (m, 1)) * rng.uniform(0.3, 1.2, (m, 1)),
        yaw=rng.uniform(-np.pi, np.pi, m),
        velocity=rng.normal(0, 1.0, (m, 2)),
        label=label,
        score=rng.uniform(0.05, 0.35, m),
        attribute=np.full(m, -1, np.int64),
    )
    return _concat(det, fa)


def _concat(a: Boxes, b: Boxes) -> Boxes:
    return Boxes(
        *(
            np.concatenate([getattr(a, k), getattr(b, k)])
            for k in ("center", "size", "yaw", "velocity", "label", "score", "attribute")
        )
    )


SOURCE = "noisy ground truth (not a detector)"  # how results of this stand-in are labelled


class NoisyGroundTruth:
    """Noisy detections of a dataroot's frames, one frame at a time, in any order of frames.

    The per-instance AR(1) centre errors live here between calls, so a results file
    (every frame in turn) and a live client (only the frames it took, with gaps) draw
    from the one noise model. Over a gap of k frames the error decorrelates as it would
    have over k single steps (rho**k), so dropping frames does not make the noise jumpier.
    """

    def __init__(self, ds: Dataset, seed: int = 0, noise: NoiseModel | None = None) -> None:
        self.ds, self.noise = ds, noise or NoiseModel()
        self.rng = np.random.default_rng(seed)
        # AR(1) state per instance (stationary: standard normal)
        self.error = self.rng.normal(0, 1, (len(ds.tracks.instance_tokens), 3))
        self._last: tuple[str, int] | None = None  # (scene token, index) of the previous call

    def detect(self, frame: Frame) -> Boxes:
        """The noisy detections of one frame of the dataset (`Dataset.frames` / `frame_at`)."""
        gt = self.ds.ground_truth(frame)
        visible = gt.num_pts != 0
        inst = gt.instance[visible]
        steps = 1
        if self._last is not None and self._last[0] == frame.scene_token:
            steps = max(1, frame.index - self._last[1])
        self._last = (frame.scene_token, frame.index)
        rho = self.noise.frame_correlation**steps
        self.error[inst] = rho * self.error[inst] + np.sqrt(1 - rho**2) * self.rng.normal(
            0, 1, (len(inst), 3)
        )
        return noisy_detections(
            gt.boxes.select(visible),
            gt.visibility[visible],
            frame.ego_to_global[:2, 3],
            self.rng,
            self.noise,
            unit_error=self.error[inst],
        )


def write_noisy_results(
    dataroot: str,
    out: str,
    seed: int = 0,
    noise: NoiseModel | None = None,
    scenes: list[str] | None = None,
    progress: bool = False,
) -> dict:
    """Results for every frame of the dataroot (keyed by sample token, or the CAM_FRONT
    sample_data token for sweeps); returns the meta written."""
    noise = noise or NoiseModel()
    ds = Dataset(dataroot, scenes=scenes)
    source = NoisyGroundTruth(ds, seed, noise)
    tokens, boxes = [], []
    for frame in tqdm(ds.frames, desc="noisy-gt", unit="frame", disable=not progress):
        key = frame.sample_token if frame.is_key_frame else frame.cameras[0].sample_data_token
        tokens.append(key)
        boxes.append(source.detect(frame))
    meta = {"source": SOURCE, "seed": seed, "noise": asdict(noise)}
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    write_results(out, tokens, boxes, meta)
    return meta
