"""Detector plugins for the detector worker: the interface, a results replayer, LASP (later)."""
