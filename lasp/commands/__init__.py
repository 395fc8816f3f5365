"""Subcommands of `lasp`: each module defines `register(subparsers)` and sets `func`.

Modules must import heavy dependencies (torch, cv2, zenoh) inside their handlers so
`lasp --help` stays fast.
"""
