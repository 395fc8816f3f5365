"""Loading the nuScenes v1.0 JSON tables with errors that name the file, and token indices."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from .errors import DatasetError

T = TypeVar("T")

REQUIRED_TABLES = (
    "category",
    "attribute",
    "visibility",
    "instance",
    "sensor",
    "calibrated_sensor",
    "ego_pose",
    "log",
    "scene",
    "sample",
    "sample_data",
    "sample_annotation",
)
REQUIRED_KEYS = {
    "category": ("token", "name"),
    "attribute": ("token", "name"),
    "visibility": ("token", "level"),
    "instance": ("token", "category_token"),
    "sensor": ("token", "channel", "modality"),
    "calibrated_sensor": ("token", "sensor_token", "translation", "rotation", "camera_intrinsic"),
    "ego_pose": ("token", "timestamp", "rotation", "translation"),
    "log": ("token",),
    "scene": ("token", "name", "first_sample_token"),
    "sample": ("token", "timestamp", "scene_token"),
    "sample_data": (
        "token",
        "sample_token",
        "ego_pose_token",
        "calibrated_sensor_token",
        "timestamp",
        "is_key_frame",
        "filename",
        "prev",
        "next",
    ),
    "sample_annotation": (
        "token",
        "sample_token",
        "instance_token",
        "translation",
        "size",
        "rotation",
        "attribute_tokens",
        "prev",
        "next",
    ),
}


def find_version(dataroot: Path) -> str:
    """The single v1.0-* table folder of a dataroot (an explicit version is needed if several)."""
    if not dataroot.is_dir():
        raise DatasetError(f"{dataroot}: dataroot does not exist or is not a directory")
    found = sorted(p.name for p in dataroot.iterdir() if p.is_dir() and p.name.startswith("v1.0-"))
    if not found:
        raise DatasetError(f"{dataroot}: no v1.0-* table folder (is this a nuScenes dataroot?)")
    if len(found) > 1:
        raise DatasetError(f"{dataroot}: several table folders {found}; pass a version")
    return found[0]


class Tables:
    """All tables of one version, as lists of dicts, with a token -> row index per table."""

    def __init__(self, dataroot: Path, version: str) -> None:
        self.root = dataroot / version
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: table folder does not exist")
        self.rows: dict[str, list[dict]] = {}
        self.index: dict[str, dict[str, int]] = {}
        self._derived: dict[str, object] = {}
        for name in REQUIRED_TABLES:
            rows = self._load(name)
            self.rows[name] = rows
            self.index[name] = {r["token"]: i for i, r in enumerate(rows)}

    def _load(self, name: str) -> list[dict]:
        path = self.root / f"{name}.json"
        if not path.is_file():
            raise DatasetError(f"{path}: missing table '{name}'")
        try:
            with open(path, encoding="utf-8") as fh:
                rows = json.load(fh)
        except json.JSONDecodeError as exc:
            raise DatasetError(
                f"{path}: broken JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
            ) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise DatasetError(f"{path}: cannot read: {exc}") from None
        if not isinstance(rows, list):
            raise DatasetError(
                f"{path}: expected a JSON list of records, got {type(rows).__name__}"
            )
        keys = REQUIRED_KEYS[name]
        for i, row in enumerate(rows):
            if not isinstance(row, dict):
                raise DatasetError(f"{path}: record {i} is not an object")
            missing = [k for k in keys if k not in row]
            if missing:
                raise DatasetError(
                    f"{path}: record {i} (token {row.get('token', '?')!r}) "
                    f"lacks {', '.join(missing)}"
                )
        return rows

    def cached(self, name: str, build: Callable[[Tables], T]) -> T:
        """A structure derived from the tables, built on first use and kept."""
        if name not in self._derived:
            self._derived[name] = build(self)
        return self._derived[name]  # type: ignore[return-value]

    def get(self, table: str, token: str) -> dict:
        """The record of a token, or an error naming the table file and the dangling token."""
        try:
            return self.rows[table][self.index[table][token]]
        except KeyError:
            raise DatasetError(
                f"{self.root / (table + '.json')}: no record with token {token!r}"
            ) from None
