"""Optical-flow liquid baseline (the paper's RAFT row, with OpenCV's classical flow).

Liquid moves; a still scene does not. Dense flow between the previous and the
current control step's frame (DIS by default, Farnebäck as an option; both are
deterministic and need no training) is thresholded by magnitude: the score map
is ``min(|flow| / (2 · threshold_px), 1)``, so the σ = 0.5 mask is exactly
``|flow| ≥ threshold_px`` and σ = 0.7 is ``|flow| ≥ 1.4 · threshold_px``.

What it cannot tell apart is the point of the comparison: a steady stream looks
the same from frame to frame (little flow inside it), while the arm, the source
and a moving target all move.
"""

from __future__ import annotations

import cv2
import numpy as np

from perception.result import SegmentationResult

__all__ = ["FlowSegmenter", "dense_flow"]

METHODS = ("dis", "farneback")


def dense_flow(prev: np.ndarray, cur: np.ndarray, method: str = "dis") -> np.ndarray:
    """(H, W, 2) flow from ``prev`` to ``cur`` (RGB uint8 or grey)."""
    if method not in METHODS:
        raise ValueError(f"unknown flow method {method!r}; expected one of {METHODS}")
    if prev.shape != cur.shape:
        raise ValueError(f"flow needs two frames of one shape, got {prev.shape} and {cur.shape}")
    a = cv2.cvtColor(prev, cv2.COLOR_RGB2GRAY) if prev.ndim == 3 else prev
    b = cv2.cvtColor(cur, cv2.COLOR_RGB2GRAY) if cur.ndim == 3 else cur
    if method == "dis":
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        return dis.calc(a, b, None)
    return cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 15, 3, 5, 1.2, 0)


class FlowSegmenter:
    """Liquid mask = pixels whose flow magnitude reaches ``threshold_px`` (pixels per control step).

    ``predict(rgb)`` compares with the frame it saw last (call ``reset()`` between
    episodes; the first frame of an episode has no motion and gives an empty mask);
    ``predict_pair(prev, rgb)`` is the stateless form the dataset benchmark uses.
    """

    def __init__(self, method: str = "dis", threshold_px: float = 1.0, sigma: float = 0.5) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown flow method {method!r}; expected one of {METHODS}")
        if not (np.isfinite(threshold_px) and threshold_px > 0):
            raise ValueError(f"threshold_px must be a positive number of pixels, got {threshold_px!r}")
        if not 0.0 < sigma < 1.0:
            raise ValueError(f"sigma must be in (0, 1), got {sigma!r}")
        self.method, self.threshold_px, self.sigma = method, float(threshold_px), sigma
        self._prev: np.ndarray | None = None

    def reset(self) -> None:
        self._prev = None

    def predict_pair(self, prev: np.ndarray, rgb: np.ndarray) -> SegmentationResult:
        mag = np.linalg.norm(dense_flow(np.asarray(prev), np.asarray(rgb), self.method), axis=2)
        score = np.minimum(mag / (2.0 * self.threshold_px), 1.0).astype(np.float32)
        mask = score >= self.sigma
        return SegmentationResult(score, mask, float(mask.any()))

    def predict(self, rgb: np.ndarray) -> SegmentationResult:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"predict expects an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        prev, self._prev = self._prev, rgb.copy()
        if prev is None or prev.shape != rgb.shape:
            empty = np.zeros(rgb.shape[:2], np.float32)
            return SegmentationResult(empty, empty > 0, 0.0)
        return self.predict_pair(prev, rgb)
