"""Time dilation: emulate a platform faster than this host by playing the world slower.

One CPU here needs ~120 ms for a LASP frame, so no padding can make it answer in the
41 ms of an RTX 3090. As ASAP and sap_toolkit do, the replayer then plays at a rate
r < 1 (data time runs 1 / r times slower than wall time) and the worker pads each
frame to latency / r of wall time: in *data* time, which is what streaming scoring
sees, the latency follows the profile. The rate is chosen from the host's measured
compute, so a profile the host can reach plays in real time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lasp.shared.profiles import LatencyProfile

# padding must exceed the probe's compute by this factor, or a slow frame sets the latency:
# in a bench the worker's frame also costs decoding and the hand-off to its compute child,
# and with 1.15 a 6 Hz profile ran at 184 ms for 167 asked (paper_fig2, quiet host)
HEADROOM = 1.5
FLOOR_QUANTILE = 5.0  # the profile's fast tail (percent) that compute must fit under
RATE_STEP = 0.01  # chosen rates are multiples of this (a readable dilation in the report)
MIN_RATE = 0.02


@dataclass(frozen=True)
class Dilation:
    """The playback rate chosen for one profile, and why."""

    rate: float
    compute_ms: float | None  # the host's measured per-frame compute (None: not measured)
    floor_ms: float  # the profile's fast tail the compute has to fit under

    @property
    def factor(self) -> float:
        """Wall seconds per data second."""
        return 1.0 / self.rate

    def describe(self) -> str:
        if self.compute_ms is None:
            return (f"rate {self.rate:g} (as the experiment file sets it)" if self.rate != 1.0
                    else "real time (no model compute to dilate for)")
        if self.rate == 1.0:
            return "real time (the host's compute fits under the profile)"
        return (f"rate {self.rate:g} (time dilation x{self.factor:.2f}: compute "
                f"{self.compute_ms:.0f} ms > the profile's p{FLOOR_QUANTILE:g} "
                f"{self.floor_ms:.0f} ms / {HEADROOM:g})")


def profile_floor_ms(profile: LatencyProfile) -> float:
    """The profile's fast tail: its FLOOR_QUANTILE percentile, from many draws."""
    draws = profile.sample_ms(np.random.default_rng(0), 20_000)
    return float(np.percentile(draws, FLOOR_QUANTILE))


def choose_rate(profile: LatencyProfile, compute_ms: float | None) -> Dilation:
    """The fastest playback rate (<= 1) at which the host's compute, with headroom, fits
    under the profile's fast tail in data time: compute x HEADROOM x rate <= floor."""
    floor = profile_floor_ms(profile)
    if compute_ms is None or compute_ms <= 0 or compute_ms * HEADROOM <= floor:
        return Dilation(1.0, compute_ms, floor)
    rate = floor / (compute_ms * HEADROOM)
    rate = max(MIN_RATE, math.floor(rate / RATE_STEP) * RATE_STEP)
    return Dilation(round(rate, 4), compute_ms, floor)


def host_compute_ms(checkpoint: str | Path, threads: int = 1, precision: str = "fp32",
                    frames: int = 6, warmup: int = 2) -> float:
    """p90 of the LASP model's per-frame step on this host (random pixels of the model's
    input size, a filling memory queue), plus the JPEG decode the worker does for its 6
    cameras: what a frame costs before any padding."""
    import torch

    from lasp.shared.model import FrameBatch, load_checkpoint

    torch.set_num_threads(max(1, threads))
    model, _ = load_checkpoint(str(checkpoint), map_location="cpu")
    model.eval()
    cfg = model.cfg
    n, h, w = cfg.num_cameras, cfg.image_height, cfg.image_width
    k = torch.tensor([[w * 0.8, 0.0, w / 2], [0.0, w * 0.8, h / 2], [0.0, 0.0, 1.0]])
    ext = torch.eye(4).expand(n, 4, 4).clone()
    rng = np.random.default_rng(0)
    memory = None
    times = []
    decode_s = _decode_cost_s(rng.integers(0, 255, (h, w, 3), dtype=np.uint8)) * n
    for i in range(warmup + frames):
        images = torch.from_numpy(rng.integers(0, 255, (1, n, 3, h, w), dtype=np.uint8))
        ego = torch.eye(4, dtype=torch.float64)[None]
        batch = FrameBatch(images, k.expand(1, n, 3, 3), ext[None], ego,
                           torch.tensor([1_700_000_000_000_000 + i * 500_000]),
                           torch.tensor([False]))
        t0 = time.perf_counter()
        _, memory = model.step(batch, memory, precision)
        if i >= warmup:
            times.append((time.perf_counter() - t0 + decode_s) * 1e3)
    return float(np.percentile(times, 90))


def _decode_cost_s(image: np.ndarray) -> float:
    """Seconds to decode one JPEG of this size (encoded here, so no file is needed)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image))
    t0 = time.perf_counter()
    cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return time.perf_counter() - t0 if ok else 0.0
