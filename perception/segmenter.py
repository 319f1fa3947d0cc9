"""Trained segmenters as env perception: ``predict(rgb) -> SegmentationResult``.

``PourItSegmenter`` loads a classifier checkpoint (strictly: a missing or
mismatched file is a clear error) and turns one RGB frame into the CAM, the
liquid mask at σ, and the liquid probability. ``gym.make(..., perception="pourit")``
uses the shipped checkpoint; ``"cam"`` the plain-CAM baseline's.

Models trained on the pose-guided ROI (``"roi": true`` in their config, see
:mod:`perception.roi`) need the box: ``predict(rgb, box=...)``, or
``predict_with_poses(rgb, K, T_world_cam, source, target)``, which the env calls
with its estimated poses. Their maps come back in full-frame coordinates.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from perception.cam import generate_cam
from perception.data import normalise
from perception.models.classifier import PourItClassifier
from perception.models.decoder import DenseLiquidNet
from perception.models.mit import load_checkpoint
from perception.registry import CHECKPOINTS, SHIPPED  # noqa: F401  (re-exported)
from perception.result import SegmentationResult
from perception.roi import Box, RoiSpec, crop_roi, liquid_roi, paste_roi

DENSE_METHODS = ("afa", "supervised")  # models whose map is a decoder's output, not a CAM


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
        self.method = cfg.get("method", "pourit")
        kw = dict(last_stride=cfg.get("last_stride", 1), third_stride=cfg.get("third_stride", 2),
                  pooling=cfg.get("pooling", "max"), topk_fraction=cfg.get("topk_fraction", 0.05))
        net = DenseLiquidNet if self.method in DENSE_METHODS else PourItClassifier
        self.model = net(cfg.get("backbone", "mit_b0"), **kw)
        load_checkpoint(self.model, path)
        self.roi = RoiSpec(margin=cfg.get("roi_margin", 0.01)) if cfg.get("roi", False) else None
        self.input_size = int(cfg.get("image_size", 256))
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

    def predict(self, rgb: np.ndarray, box: Box | None = None) -> SegmentationResult:
        """CAM, mask and liquid probability of one frame; ``box`` is the ROI (required by ROI models)."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"predict expects an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        if self.roi is not None and box is None:
            raise ValueError(
                "this model was trained on the pose-guided ROI: pass box=perception.roi.liquid_roi(...) "
                "or call predict_with_poses(rgb, K, T_world_cam, source, target)"
            )
        x = crop_roi(rgb, box, self.input_size) if box is not None else rgb
        with torch.inference_mode():
            if self.method in DENSE_METHODS:
                cam, prob = self.model.score_map(normalise(x)[None], flip=self.flip)
            else:
                cam, prob = generate_cam(self.model, normalise(x)[None], flip=self.flip, gate="pred")
        cam = cam[0].numpy().astype(np.float32)
        if box is not None:
            cam = paste_roi(cam, box, rgb.shape[:2])
        return SegmentationResult(cam, cam >= self.sigma, float(prob[0]))

    def predict_with_poses(
        self, rgb: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, source, target
    ) -> SegmentationResult:
        """``predict`` with the ROI built from the estimated container poses (whole frame for non-ROI models)."""
        box = None
        if self.roi is not None:
            box = liquid_roi(K, T_world_cam, source, target, np.asarray(rgb).shape[:2], self.roi)
        return self.predict(rgb, box)
