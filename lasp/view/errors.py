"""The one error type of `lasp view`: its message is the whole one-line reason (exit 2)."""

from __future__ import annotations


class ViewError(Exception):
    """A run, method, scene or dataroot that cannot be shown; ``str(err)`` is one line."""
