"""Trained segmenters as env perception: ``predict(rgb) -> SegmentationResult``.

``PourItSegmenter`` loads a classifier checkpoint (strictly: a missing or
mismatched file is a clear error) and turns one RGB frame into the CAM, the
liquid mask at σ, and the liquid probability. ``gym.make(..., perception="pourit")``
uses the shipped checkpoint; ``"cam"`` the plain-CAM baseline's.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from perception.cam import generate_cam
from perception.data import normalise
from perception.models.classifier import PourItClassifier
from perception.models.mit import load_checkpoint

CHECKPOINTS = Path(__file__).parent / "checkpoints"
SHIPPED = {"pourit": CHECKPOINTS / "pourit_b0.pt", "cam": CHECKPOINTS / "cam_b0.pt"}


@dataclass
class SegmentationResult:
    cam: np.ndarray  # (H, W) float32 in [0, 1], zero when no liquid is predicted
    mask: np.ndarray  # (H, W) bool, cam >= sigma
    score: float  # probability that liquid is flowing


class PourItSegmenter:
    """A trained classifier used as a liquid segmenter (CAM thresholded at ``sigma``)."""

    def __init__(
        self, checkpoint: str | Path | None = None, sigma: float = 0.5, flip: bool = True, threads: int | None = None
    ):
        path = Path(checkpoint) if checkpoint is not None else SHIPPED["pourit"]
        if not path.is_file():
            raise ValueError(f"checkpoint {str(path)!r} not found")
        if not 0.0 < sigma < 1.0:
            raise ValueError(f"sigma must be in (0, 1), got {sigma!r}")
        config_path = path.with_suffix(".json")
        if not config_path.is_file() and (path.parent / "config.json").is_file():
            config_path = path.parent / "config.json"  # a `pourit train` run folder
        if not config_path.is_file():
            raise ValueError(f"checkpoint config {str(config_path)!r} not found (it sits next to the .pt file)")
        cfg = json.loads(config_path.read_text())
        self.model = PourItClassifier(cfg.get("backbone", "mit_b0"), last_stride=cfg.get("last_stride", 1))
        load_checkpoint(self.model, path)
        self.model.eval()
        self.sigma, self.flip = sigma, flip
        if threads is not None:
            torch.set_num_threads(threads)

    @classmethod
    def shipped(cls, name: str, **kwargs) -> PourItSegmenter:
        if name not in SHIPPED:
            raise ValueError(f"no shipped segmenter {name!r}; expected one of {sorted(SHIPPED)}")
        if not SHIPPED[name].is_file():
            raise ValueError(
                f"checkpoint {str(SHIPPED[name])!r} is missing: no trained {name!r} model ships in this checkout; "
                f"train one with `pourit train --method {name}` and pass PourItSegmenter('runs/.../model.pt')"
            )
        return cls(SHIPPED[name], **kwargs)

    def predict(self, rgb: np.ndarray) -> SegmentationResult:
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"predict expects an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        with torch.no_grad():
            cam, prob = generate_cam(self.model, normalise(rgb)[None], flip=self.flip, gate="pred")
        cam = cam[0].numpy().astype(np.float32)
        return SegmentationResult(cam, cam >= self.sigma, float(prob[0]))
