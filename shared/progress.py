"""Progress bars for long work: tqdm's where it is installed, else a quiet stand-in.

Training and world generation also run on machines with only torch, numpy, msgpack
and opencv (`deploy/train/gpu.sh`); there the stand-in keeps the same calls and prints
nothing (the training log and the command's own summary still say how far it got).
"""

from __future__ import annotations

from typing import Any


class _Quiet:
    """The part of tqdm's interface the project uses, doing nothing."""

    def __init__(self, *_: Any, **__: Any) -> None:
        pass

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix(self, *_: Any, **__: Any) -> None:
        pass

    def set_postfix_str(self, *_: Any, **__: Any) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> _Quiet:
        return self

    def __exit__(self, *_: Any) -> None:
        pass


def progress_bar(**kwargs: Any) -> Any:
    """A tqdm bar with these arguments, or the quiet stand-in without tqdm."""
    try:
        from tqdm import tqdm
    except ImportError:
        return _Quiet()
    return tqdm(**kwargs)
