"""What every segmenter returns (torch-free, so that the flow baseline needs no torch)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SegmentationResult:
    cam: np.ndarray  # (H, W) float32 score map in [0, 1] (the CAM, a probability, a flow score)
    mask: np.ndarray  # (H, W) bool, cam >= sigma
    score: float  # probability that liquid is flowing
