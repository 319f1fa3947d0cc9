"""Image-space pieces the see-through layers share (the stream, the contents, glass).

Each layer is composited inside the bounding box of its pixels only (a frame's liquid covers a few percent of
it), and each refracts what is behind it the same way: a lens whose thickness is a blurred coverage map shifts
the background along that map's gradient.
"""

from __future__ import annotations

import cv2
import numpy as np

Box = tuple[slice, slice]


def padded_box(mask: np.ndarray, pad: int) -> Box | None:
    """Rows and columns of ``mask``'s bounding box grown by ``pad`` (clipped to the image); None if it is empty."""
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return None
    h, w = mask.shape[:2]
    return slice(max(ys.min() - pad, 0), min(ys.max() + pad + 1, h)), slice(max(xs.min() - pad, 0),
                                                                        min(xs.max() + pad + 1, w))


def refract(img: np.ndarray, lens: np.ndarray, strength: float) -> np.ndarray:
    """``img`` (float) seen through a lens of thickness ``lens``: sampled ``strength`` px against its gradient
    (a negative strength samples along it)."""
    gx = cv2.Sobel(lens, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(lens, cv2.CV_32F, 0, 1, ksize=3)
    yy, xx = np.mgrid[0 : img.shape[0], 0 : img.shape[1]].astype(np.float32)
    return cv2.remap(img, xx - strength * gx, yy - strength * gy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def paste(rgb: np.ndarray, box: Box, out: np.ndarray) -> np.ndarray:
    """A copy of ``rgb`` with the float image ``out`` (in [0, 1]) written into ``box``."""
    result = rgb.copy()
    result[box] = np.clip(out * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return result
