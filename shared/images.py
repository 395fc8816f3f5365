"""Image decoding shared by the dataset reader and detector plugins."""

from __future__ import annotations

import cv2
import numpy as np


def decode_jpeg(data: bytes) -> np.ndarray | None:
    """A BGR uint8 image (H, W, 3) from encoded bytes, or None if they do not decode."""
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
