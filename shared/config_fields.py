"""Strict config files: the keys of a mapping that name no field of a config dataclass.

Config dataclasses refuse unknown keys (a misspelt option must fail, not be
ignored); each names the offenders in its own error type and wording.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any


def unknown_fields(cls: type, data: Mapping[str, Any]) -> list[str]:
    """Sorted keys of `data` that are not fields of the dataclass `cls`."""
    return sorted(set(data) - {f.name for f in fields(cls)})
