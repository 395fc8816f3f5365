"""LASP-Stream: latency-aware 3D streaming perception benchmark."""
__version__ = "0.1.0"
