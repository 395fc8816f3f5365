"""Multi-camera frames: one sweep of every camera, in time order, with calibration and poses."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import make_pose
from ..images import decode_jpeg
from .errors import DatasetError
from .tables import Tables


@dataclass(frozen=True)
class CameraView:
    """One camera image of a frame; the image is read only when asked for."""

    channel: str
    path: Path
    timestamp: int  # us, data clock
    intrinsic: np.ndarray  # (3, 3)
    sensor_to_ego: np.ndarray  # (4, 4)
    ego_to_global: np.ndarray  # (4, 4) at this camera's own timestamp
    sample_data_token: str

    def jpeg_bytes(self) -> bytes:
        try:
            return self.path.read_bytes()
        except OSError as exc:
            raise DatasetError(f"{self.path}: cannot read image: {exc.strerror}") from None

    def load_image(self) -> np.ndarray:
        """The decoded image (H, W, 3) uint8 BGR."""
        img = decode_jpeg(self.jpeg_bytes())
        if img is None:
            raise DatasetError(f"{self.path}: not a decodable image")
        return img


@dataclass(frozen=True)
class Frame:
    """All cameras at one sweep of a scene. `timestamp` is the reference camera's."""

    scene_token: str
    scene_name: str
    index: int  # position in its scene
    timestamp: int  # us
    is_key_frame: bool
    sample_token: str  # its sample if a key frame, else the nearest one
    cameras: tuple[CameraView, ...]

    @property
    def ego_to_global(self) -> np.ndarray:
        return self.cameras[0].ego_to_global

    def camera(self, channel: str) -> CameraView:
        for cam in self.cameras:
            if cam.channel == channel:
                return cam
        raise KeyError(channel)


def camera_chains(tables: Tables, scene: dict) -> dict[str, list[dict]]:
    """Every camera's sample_data of a scene, in time order (key frames and sweeps)."""
    first = tables.get("sample", scene["first_sample_token"])
    # The first sample's data gives one record per channel; walk back then forward via prev/next.
    chains: dict[str, list[dict]] = {}
    starts: dict[str, dict] = {}
    for sd in _sample_camera_data(tables, first["token"]):
        channel = _channel(tables, sd)
        rec = sd
        while rec["prev"]:
            prev = tables.get("sample_data", rec["prev"])
            if _scene_of(tables, prev) != scene["token"]:
                break
            rec = prev
        starts[channel] = rec
    for channel, rec in starts.items():
        chain = [rec]
        while rec["next"]:
            rec = tables.get("sample_data", rec["next"])
            if _scene_of(tables, rec) != scene["token"]:
                break
            chain.append(rec)
        chains[channel] = chain
    return chains


def _sample_camera_data(tables: Tables, sample_token: str) -> list[dict]:
    return tables.cached("camera_data_by_sample", _index_camera_data).get(sample_token, [])


def _index_camera_data(tables: Tables) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for sd in tables.rows["sample_data"]:
        if sd["is_key_frame"] and _modality(tables, sd) == "camera":
            out.setdefault(sd["sample_token"], []).append(sd)
    return out


def _modality(tables: Tables, sd: dict) -> str:
    cs = tables.get("calibrated_sensor", sd["calibrated_sensor_token"])
    return tables.get("sensor", cs["sensor_token"])["modality"]


def _channel(tables: Tables, sd: dict) -> str:
    cs = tables.get("calibrated_sensor", sd["calibrated_sensor_token"])
    return tables.get("sensor", cs["sensor_token"])["channel"]


def _scene_of(tables: Tables, sd: dict) -> str:
    return tables.get("sample", sd["sample_token"])["scene_token"]


def build_frames(
    tables: Tables,
    dataroot: Path,
    scene: dict,
    channels: tuple[str, ...],
    reference: str = "CAM_FRONT",
) -> list[Frame]:
    """Group the scene's camera sweeps into frames, one per sweep of the reference camera.

    Each other camera contributes its sweep nearest in time (nuScenes cameras fire a few
    tens of ms apart; the synthetic world's are synchronised).
    """
    chains = camera_chains(tables, scene)
    missing = [c for c in channels if c not in chains]
    if missing:
        raise DatasetError(f"{tables.root}: scene {scene['name']} has no data for {missing}")
    times = {c: np.array([sd["timestamp"] for sd in chains[c]], np.int64) for c in channels}
    frames = []
    for i, ref in enumerate(chains[reference]):
        t = int(ref["timestamp"])
        views = []
        for channel in channels:
            k = int(np.argmin(np.abs(times[channel] - t)))
            views.append(_view(tables, dataroot, chains[channel][k], channel))
        frames.append(
            Frame(
                scene["token"],
                scene["name"],
                i,
                t,
                bool(ref["is_key_frame"]),
                ref["sample_token"],
                tuple(views),
            )
        )
    return frames


def _view(tables: Tables, dataroot: Path, sd: dict, channel: str) -> CameraView:
    cs = tables.get("calibrated_sensor", sd["calibrated_sensor_token"])
    pose = tables.get("ego_pose", sd["ego_pose_token"])
    k = np.asarray(cs["camera_intrinsic"], dtype=np.float64)
    if k.shape != (3, 3):
        raise DatasetError(
            f"{tables.root / 'calibrated_sensor.json'}: {cs['token']} has no 3x3 camera_intrinsic"
        )
    return CameraView(
        channel=channel,
        path=dataroot / sd["filename"],
        timestamp=int(sd["timestamp"]),
        intrinsic=k,
        sensor_to_ego=make_pose(cs["rotation"], cs["translation"]),
        ego_to_global=make_pose(pose["rotation"], pose["translation"]),
        sample_data_token=sd["token"],
    )
