"""The bus's errors: one for what cannot be set up, one for what has ended."""

from __future__ import annotations


class BusError(RuntimeError):
    """The session could not be opened or used (bad endpoint, port in use...)."""


class BusClosed(BusError):
    """The bus (or this inbox) is closed: no more messages will come."""
