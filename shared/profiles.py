"""Platform latency profiles (deploy/profiles/*.json): distributions a worker pads its
processing time to, so a fast machine can stand in for a slow one. Achieved latencies are
always measured, never taken from the profile."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

PROFILE_DIR = Path(__file__).resolve().parents[1] / "deploy" / "profiles"
NO_PROFILE = ("", "none")  # profile values that turn latency padding off


class ProfileError(ValueError):
    """A profile file is missing or malformed."""


@dataclass(frozen=True)
class LatencyProfile:
    name: str
    median_ms: float
    sigma: float
    min_ms: float
    max_ms: float
    description: str = ""
    quantiles_ms: tuple[float, ...] = ()  # an empirical profile: quantiles at 0, 1/(Q-1), .., 1
    fps: float | None = None  # the platform's published frame rate the median comes from

    def scaled(self, factor: float) -> LatencyProfile:
        """The same distribution with every latency multiplied by `factor` (time dilation:
        a data-time profile played at rate r is padded in wall time by factor 1 / r)."""
        if not factor > 0:
            raise ProfileError(f"a profile scale must be > 0, got {factor}")
        return replace(
            self,
            median_ms=self.median_ms * factor,
            min_ms=self.min_ms * factor,
            max_ms=self.max_ms * factor,
            quantiles_ms=tuple(q * factor for q in self.quantiles_ms),
        )

    def sample_ms(self, rng: np.random.Generator, n: int | None = None) -> np.ndarray | float:
        """Latency draws in ms: from the recorded quantiles if any, else the lognormal."""
        if self.quantiles_ms:
            q = np.asarray(self.quantiles_ms)
            u = rng.random(n)
            x = np.interp(u * (len(q) - 1), np.arange(len(q)), q)
        else:
            with np.errstate(over="ignore"):  # a huge sigma overflows to inf: clipped below
                x = self.median_ms * np.exp(self.sigma * rng.standard_normal(n))
        x = np.clip(x, self.min_ms, self.max_ms)
        return float(x) if n is None else x


RATE_PREFIX = "fps:"  # `fps:4`: a streaming rate of 4 Hz, i.e. a median latency of 250 ms
RATE_SIGMA = 0.1  # the spread of such a profile (assumed, as the platform profiles' is)


def rate_profile(fps: float, sigma: float = RATE_SIGMA) -> LatencyProfile:
    """A detector that answers at `fps` frames a second: median 1000 / fps ms, lognormal
    `sigma`, clipped to [0.7, 2.0] x the median like the platform profiles (Fig. 2 sweeps)."""
    if not (fps > 0 and np.isfinite(fps)):
        raise ProfileError(f"a streaming rate must be > 0 frames a second, got {fps}")
    median = 1000.0 / fps
    return LatencyProfile(
        name=f"{RATE_PREFIX}{fps:g}", median_ms=median, sigma=sigma, min_ms=0.7 * median,
        max_ms=2.0 * median, fps=fps,
        description=f"a detector at {fps:g} FPS (median {median:.1f} ms; sigma {sigma:g} "
        "assumed)",
    )


def load_profile(name_or_path: str) -> LatencyProfile:
    """A profile by name (deploy/profiles/NAME.json), by path, or `fps:N` (a rate)."""
    if str(name_or_path).startswith(RATE_PREFIX):
        text = str(name_or_path)[len(RATE_PREFIX):]
        try:
            fps = float(text)
        except ValueError:
            raise ProfileError(
                f"{name_or_path!r}: fps:N wants a number of frames a second") from None
        return rate_profile(fps)
    path = Path(name_or_path)
    if not path.suffix:
        path = PROFILE_DIR / f"{name_or_path}.json"
    try:
        found = path.is_file()
    except OSError as exc:  # a name too long for the file system (the fuzzer's): no profile
        raise ProfileError(f"{str(path)[:120]}: no such latency profile ({exc.strerror})"
                           ) from None
    if not found:
        known = sorted(p.stem for p in PROFILE_DIR.glob("*.json"))
        raise ProfileError(f"{path}: no such latency profile (known: {', '.join(known)})")
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError) as exc:  # JSONDecodeError, UnicodeDecodeError
        raise ProfileError(f"{path}: malformed latency profile (not JSON: {exc})") from None
    except RecursionError:
        raise ProfileError(f"{path}: malformed latency profile (nested too deep)") from None
    if not isinstance(d, dict):
        raise ProfileError(f"{path}: malformed latency profile (a JSON object, not a "
                           f"{type(d).__name__})")
    prof = _profile_of(d, path)
    figures = (prof.median_ms, prof.sigma, prof.min_ms, prof.max_ms, *prof.quantiles_ms)
    if not all(math.isfinite(x) for x in figures):  # NaN passed every comparison below
        raise ProfileError(f"{path}: median_ms, sigma, min_ms, max_ms and quantiles_ms "
                           "must be finite numbers")
    if prof.median_ms <= 0 or prof.sigma < 0 or prof.min_ms > prof.max_ms:
        raise ProfileError(f"{path}: needs median_ms > 0, sigma >= 0 and min_ms <= max_ms")
    if prof.fps is not None and not (
        prof.fps > 0 and abs(prof.median_ms - 1000.0 / prof.fps) <= 0.01 * prof.median_ms
    ):
        raise ProfileError(
            f"{path}: fps {prof.fps:g} gives a median of 1000 / fps = "
            f"{1000.0 / prof.fps if prof.fps > 0 else float('inf'):.1f} ms, not {prof.median_ms:g}"
        )
    if prof.quantiles_ms and any(np.diff(prof.quantiles_ms) < 0):
        raise ProfileError(f"{path}: quantiles_ms must be non-decreasing")
    return prof


def _number(d: dict, key: str, path: Path, default: float | None = None) -> float:
    """`d[key]` as a float; a missing, non-numeric or out-of-range one names the field and
    the file (bool, a list or 10**400 each ended as a TypeError or OverflowError before)."""
    if key not in d:
        if default is None:
            raise ProfileError(f"{path}: malformed latency profile: no {key!r} (a number)")
        return default
    x = d[key]
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise ProfileError(f"{path}: malformed latency profile: {key!r} is a number, "
                           f"not {type(x).__name__}")
    try:
        return float(x)
    except OverflowError:
        raise ProfileError(f"{path}: malformed latency profile: {key!r} is out of range") from None


def _profile_of(d: dict, path: Path) -> LatencyProfile:
    """The profile a document describes, each field checked for its type."""
    if "name" not in d:
        raise ProfileError(f"{path}: malformed latency profile: no 'name'")
    quantiles = d.get("quantiles_ms", [])
    if not isinstance(quantiles, list):
        raise ProfileError(f"{path}: malformed latency profile: 'quantiles_ms' is a list "
                           "of numbers")
    return LatencyProfile(
        name=str(d["name"]),
        median_ms=_number(d, "median_ms", path),
        sigma=_number(d, "sigma", path, 0.0),
        min_ms=_number(d, "min_ms", path, 0.0),
        max_ms=_number(d, "max_ms", path, 1e9),
        description=str(d.get("description", "")),
        quantiles_ms=tuple(_number({"quantiles_ms": q}, "quantiles_ms", path)
                           for q in quantiles),
        fps=None if d.get("fps") is None else _number(d, "fps", path),
    )


def profile_from_latencies(name: str, latencies_ms: np.ndarray, description: str) -> dict:
    """A profile document measured from a run's processing latencies (for `lasp profile record`)."""
    x = np.asarray(latencies_ms, dtype=np.float64)
    x = x[np.isfinite(x) & (x > 0)]
    if len(x) < 5:
        raise ProfileError(f"need at least 5 measured latencies to record a profile, got {len(x)}")
    logs = np.log(x)
    return {
        "name": name,
        "description": description,
        "distribution": "empirical",
        "median_ms": float(np.median(x)),
        "sigma": float(np.std(logs)),
        "min_ms": float(x.min()),
        "max_ms": float(x.max()),
        "quantiles_ms": np.quantile(x, np.linspace(0, 1, 21)).round(3).tolist(),
        "samples": len(x),
    }
