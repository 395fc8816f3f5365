"""Detector plugins for the detector worker: the interface (`base`), the plugins by name
(`registry`), a results replayer (`replay`) and the LASP model (`lasp`)."""
