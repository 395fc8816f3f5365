"""One colour per thing shown, the same in the recording and the video (RGB; OpenCV takes BGR)."""

from __future__ import annotations

GT_RGB = (80, 200, 90)
# tab10 without its green (GT's): blue, orange, red, purple, brown, pink, grey, olive, cyan
_METHODS_RGB = ((31, 119, 180), (255, 127, 14), (214, 39, 40), (148, 103, 189), (140, 86, 75),
                (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))


def method_rgb(k: int) -> tuple[int, int, int]:
    """The colour of the k-th method shown."""
    return _METHODS_RGB[k % len(_METHODS_RGB)]


def bgr(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    return rgb[2], rgb[1], rgb[0]
