"""Trained segmenters as env perception: ``predict(rgb) -> SegmentationResult``.

:class:`LearnedSegmenter` loads the checkpoint of any learned method (``pourit``,
``cam``, ``afa``, ``supervised``, or one of your own: see :mod:`perception.methods`),
strictly: a missing or mismatched file is a clear error. The checkpoint's training
config (the ``.json`` beside it, or a run folder's ``config.json``) names the method;
the method object builds the model and turns one RGB frame into its score map (a CAM,
or a dense head's probability), from which come the liquid mask at σ and the liquid
probability. ``gym.make(..., perception=NAME)`` gets one on the shipped checkpoint via
:func:`perception.factory.make_perception`; the flow baseline is not a learned
segmenter (:mod:`perception.flow`).

Models trained on the pose-guided ROI (``"roi": true`` in their config, see
:mod:`perception.geometry.roi`) need the box: ``predict(rgb, box=...)``, or
``predict_with_poses(rgb, K, T_world_cam, source, target)``, which the env calls
with its estimated poses. Their maps come back in full-frame coordinates.

Once loaded, eval-mode BatchNorms are folded into their convolutions and the weights made channels-last
(``optimise``, :mod:`perception.models.inference`: the same function, a faster step).

The model is built and loaded on one thread and predicts behind a fork guard (:mod:`perception.torch_threads`),
so an env holding one can be built in a parent that then forks (``AsyncVectorEnv``, a fork pool) without hanging
the children.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from perception.data.datasets import normalise
from perception.geometry.roi import Box, crop_roi, liquid_roi, paste_roi
from perception.methods.loader import make_method
from perception.models.inference import optimise_for_inference
from perception.models.mit import load_checkpoint
from perception.result import SegmentationResult
from perception.torch_threads import fork_guard, single_threaded
from perception.training.checkpoint_config import read_checkpoint_config


class LearnedSegmenter:
    """A trained model of any learned method used as a liquid segmenter (its score map thresholded at ``sigma``).

    ``gate``: the classifier's liquid probability at or below which a frame's map is zero (0: no gate). The gate
    keeps an ungated map's noise off dry frames, but a classifier trained on streams that enter the target scores
    a stream that misses it — what a controller most needs to see — low: the shipped PourIt! is read ungated
    (:data:`perception.registry.MODELS` holds each model's gate; docs/perception.md).
    """

    def __init__(
        self, checkpoint: str | Path, sigma: float = 0.5, flip: bool = True, threads: int | None = None,
        optimise: bool = True, gate: float = 0.5,
    ):
        path = Path(checkpoint)
        if not path.is_file():
            raise ValueError(f"checkpoint {str(path)!r} not found")
        if not 0.0 < sigma < 1.0:
            raise ValueError(f"sigma must be in (0, 1), got {sigma!r}")
        if not 0.0 <= gate < 1.0:
            raise ValueError(f"gate must be in [0, 1), got {gate!r}")
        cfg = read_checkpoint_config(path)
        self.checkpoint = path  # which weights: one model key is one file everywhere
        self.method = make_method(cfg)
        with single_threaded():  # building must not start the thread pool a forked child would inherit dead
            self.model = self.method.build_model()
            load_checkpoint(self.model, path)
            self.model.eval()
            if optimise:  # the same function, a faster step (perception.models.inference)
                optimise_for_inference(self.model)
        self.roi = cfg.roi_spec
        self.input_size = cfg.image_size
        self.sigma, self.flip, self.gate = sigma, flip, gate
        if threads is not None:
            torch.set_num_threads(threads)

    def predict(self, rgb: np.ndarray, box: Box | None = None) -> SegmentationResult:
        """Score map, mask and liquid probability of one frame; ``box`` is the ROI (required by ROI models)."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"predict expects an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        if self.roi is not None and box is None:
            raise ValueError(
                "this model was trained on the pose-guided ROI: pass box=perception.geometry.roi.liquid_roi(...) "
                "or call predict_with_poses(rgb, K, T_world_cam, source, target)"
            )
        x = crop_roi(rgb, box, self.input_size) if box is not None else rgb
        fork_guard()
        with torch.inference_mode():
            cam, prob = self.method.score_map(self.model, normalise(x)[None], flip=self.flip, gate=self.gate)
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
