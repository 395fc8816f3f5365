"""Detector plugins by name, as the detector service's `--detector` spells them.

A static table, so reading it imports no plugin (and no torch): a plugin's module
is imported when it is built or asked about, and the plugins never import this.
"""

from __future__ import annotations

import importlib
import inspect

from .base import Detector

PLUGINS: dict[str, str] = {  # name -> "module:class", the module relative to this package
    "lasp": ".lasp:LaspPlugin",
    "replay": ".replay:ReplayPlugin",
}


def _factory(name: str) -> type[Detector] | None:
    spec = PLUGINS.get(name)
    if spec is None:
        return None
    module, _, cls = spec.partition(":")
    return getattr(importlib.import_module(module, __package__), cls)


def make_detector(name: str, **options: object) -> Detector:
    """A detector plugin by name (`lasp`, `replay`)."""
    factory = _factory(name)
    if factory is None:
        raise ValueError(f"unknown detector {name!r}; known: {', '.join(sorted(PLUGINS))}")
    return factory(**options)


def detector_accepts(name: str, option: str) -> bool:
    """Whether plugin `name` takes keyword option `option` (or any keyword)."""
    factory = _factory(name)
    if factory is None:
        return False
    try:
        params = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return False
    named = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return any(
        (p.name == option and p.kind in named) or p.kind is inspect.Parameter.VAR_KEYWORD
        for p in params
    )
