"""What a learned perception method is: the model it trains, its losses for one batch, its score map.

In the style of pytorch-grad-cam: the training loop, the evaluation and the segmenter are shared, and a method is a
small object on top of :class:`LearnedMethod`. Two bases hold what methods share:

* :class:`CamMethod` — a :class:`~perception.models.classifier.PourItClassifier` whose score map is its CAM
  (:func:`perception.cam.pipeline.generate_cam`, prediction-gated); a CAM variant swaps :attr:`CamMethod.cam_fn`. Its
  :meth:`CamMethod.forward_train` adds the optional regularisers (config ``flip_equivariance``,
  ``scale_equivariance``, ``erase_weight``).
* :class:`DenseMethod` — a :class:`~perception.models.decoder.DenseLiquidNet` whose score map is its decoder's
  (:meth:`~perception.models.decoder.DenseLiquidNet.score_map`).
"""

from __future__ import annotations

from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from perception.cam.losses import flip_equivariance_loss, scale_equivariance_loss
from perception.cam.pipeline import CamFn, cam_from_features, generate_cam, normalise_cam
from perception.models.classifier import PourItClassifier
from perception.models.decoder import DenseLiquidNet
from perception.training.config import TrainConfig

__all__ = ["LearnedMethod", "CamMethod", "DenseMethod", "LOSS_PARTS"]

ERASE_SHARPNESS, ERASE_THRESHOLD = 10.0, 0.5  # GAIN's soft mask: sigmoid(10 (CAM - 0.5))
LOSS_PARTS = ("l_pos", "l_neg", "l_aff", "l_seg")  # logged for every method (zero where a method has no such term)


class LearnedMethod:
    """One learned perception method, built from its training config.

    Subclasses set :attr:`dense` and, if they learn from the train masks, :attr:`reads_train_masks`, and implement
    :meth:`build_model`, :meth:`losses` and :meth:`score_map`. A method holding modules of its own (not trained, not
    saved: e.g. AFA's refinement) moves them in :meth:`to`.
    """

    dense: ClassVar[bool] = False  # whether the model has a dense (decoder) head
    reads_train_masks: ClassVar[bool] = False  # True only for full supervision: the train loop then loads the masks
    uses_teacher: ClassVar[bool] = False  # True for stage 2: it reads ``teacher_checkpoint``
    # True for a CAM score map: where ``flip_equivariance``, ``scale_equivariance`` and ``erase_weight`` mean something
    has_cam_map: ClassVar[bool] = False

    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        name = f"method {cfg.method!r} ({type(self).__name__})"
        if cfg.teacher_checkpoint is not None and not self.uses_teacher:
            raise ValueError(f"config teacher_checkpoint {cfg.teacher_checkpoint!r}: {name} has no teacher "
                             "(stage-2 methods do)")
        for key in ("flip_equivariance", "scale_equivariance", "erase_weight"):
            if getattr(cfg, key) and not self.has_cam_map:
                raise ValueError(f"config {key} {getattr(cfg, key)!r}: {name} has no CAM score map to regularise "
                                 "(CAM methods do)")

    def model_kwargs(self) -> dict:
        """The architecture keywords of the config that every model class takes."""
        cfg = self.cfg
        kwargs = dict(last_stride=cfg.last_stride, third_stride=cfg.third_stride, pooling=cfg.pooling,
                      topk_fraction=cfg.topk_fraction)
        if cfg.dilations is not None:  # a CNN keyword; left out otherwise so that MiT never sees it
            kwargs["dilations"] = cfg.dilations
        return kwargs

    def build_model(self) -> PourItClassifier:
        """A freshly initialised model of this method (its state-dict keys are the checkpoint's)."""
        raise NotImplementedError

    def losses(self, model: nn.Module, batch: dict, step: int) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        """(total loss, image logits (B, 1), named loss terms for the log) of one training batch at ``step``."""
        raise NotImplementedError

    def score_map(self, model: nn.Module, images: Tensor, flip: bool = True,
                  gate: float = 0.5) -> tuple[Tensor, Tensor]:
        """Score maps (B, H, W) in [0, 1] at the input size and the liquid probability (B,), each map zero where
        that probability is at most ``gate`` (0: no gate); the caller picks the grad mode and the model's
        train/eval mode."""
        raise NotImplementedError

    def batch_targets(self, batch: dict) -> dict[str, Tensor]:
        """Per-batch targets that do not depend on the model being trained (a stage-2 teacher's pseudo labels),
        added to the batch before :meth:`losses` sees it. The training loop computes them on its batch-drawing
        thread (:mod:`perception.training.prefetch`), beside the model's step, so they must draw from no random
        stream. None here."""
        return {}

    def to(self, device: torch.device | str) -> LearnedMethod:
        """Move the method's own modules (none here) to ``device``; returns self."""
        return self

    def prepare(self, model: nn.Module) -> None:
        """Called once by the training loop on the freshly built model, before any saved state is loaded into it
        (a stage-2 method loads its teacher here and may start the model from it). Nothing here."""

    @staticmethod
    def parts(l_cls: Tensor, **terms: Tensor) -> dict[str, Tensor]:
        """The logged terms: ``l_cls``, then every :data:`LOSS_PARTS` term (zero unless given), then the rest."""
        zero = torch.zeros(())
        return {"l_cls": l_cls, **{k: terms.pop(k, zero) for k in LOSS_PARTS}, **terms}


class CamMethod(LearnedMethod):
    """A classifier whose score map is its prediction-gated CAM."""

    dense = False
    has_cam_map = True
    cam_fn: ClassVar[CamFn] = staticmethod(cam_from_features)  # (F4, classifier weight) -> raw map (B, h, w)

    def build_model(self) -> PourItClassifier:
        return PourItClassifier(self.cfg.backbone, **self.model_kwargs())

    def forward_train(self, model: nn.Module, images: Tensor, labels: Tensor,
                      step: int) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        """Logits and F4 of a training batch, and the weighted regularisers that are on: ``l_eq`` (the equivariance
        terms, config ``flip_equivariance`` / ``scale_equivariance``) and ``l_erase`` (``erase_weight``, from
        iteration ``erase_start``). A method adds their sum to its loss and logs each.

        With the flip term on, the batch and its mirror go through one forward pass, so BatchNorm's running averages
        move once per iteration; its batch statistics are nearly those of the batch alone (a mirror has the same
        pixels, which strided convolutions sample at other places). The shrunk and the erased batches are passes of
        their own.
        """
        cfg = self.cfg
        terms: dict[str, Tensor] = {}
        n = images.shape[0]
        weight = model.classifier.weight
        if cfg.flip_equivariance:
            logits, f4 = model(torch.cat([images, images.flip(-1)]))
            terms["l_eq"] = cfg.flip_equivariance * flip_equivariance_loss(self.cam_fn(f4[:n], weight),
                                                                           self.cam_fn(f4[n:], weight), labels)
            logits, f4 = logits[:n], f4[:n]
        else:
            logits, f4 = model(images)
        if cfg.scale_equivariance:
            small = F.interpolate(images, scale_factor=cfg.equivariance_scale, mode="bilinear", align_corners=False,
                                  antialias=True)
            _, f4_small = model(small)
            term = cfg.scale_equivariance * scale_equivariance_loss(self.cam_fn(f4, weight),
                                                                    self.cam_fn(f4_small, weight), labels)
            terms["l_eq"] = terms["l_eq"] + term if "l_eq" in terms else term
        if cfg.erase_weight and step >= cfg.erase_start:
            terms["l_erase"] = cfg.erase_weight * self.erasing_term(model, images, labels, f4)
        return logits, f4, terms

    def erasing_term(self, model: nn.Module, images: Tensor, labels: Tensor, f4: Tensor) -> Tensor:
        """The liquid probability of each positive with its own CAM erased (GAIN's attention mining), to minimise.

        A CAM beside the stream, or on the source's mouth above it, classifies right and localises wrong; erasing
        such a map leaves the stream in the picture, and the classifier still says "liquid". Asking that the image
        without its CAM region be scored as dry moves the map onto what the label is about. The soft mask is the
        per-image min-max CAM through a steep sigmoid (threshold 0.5, as GAIN), the erased pixels are set to the
        normalised mean colour (0). An image is compared with itself erased, never with its twin (docs/evaluation.md).
        """
        positive = labels.reshape(-1) > 0.5
        if not positive.any():
            return f4.sum() * 0.0
        cam = normalise_cam(self.cam_fn(f4[positive], model.classifier.weight))
        cam = F.interpolate(cam[:, None], size=images.shape[-2:], mode="bilinear", align_corners=False)
        soft = torch.sigmoid(ERASE_SHARPNESS * (cam - ERASE_THRESHOLD))
        logits, _ = model(images[positive] * (1.0 - soft))
        return torch.sigmoid(logits).mean()

    def score_map(self, model: nn.Module, images: Tensor, flip: bool = True,
                  gate: float = 0.5) -> tuple[Tensor, Tensor]:
        return generate_cam(model, images, flip=flip, gate="pred" if gate > 0.0 else None, cam_fn=self.cam_fn,
                            threshold=gate)


class DenseMethod(LearnedMethod):
    """A classifier plus a decoder and an affinity head; its score map is the decoder's, gated by the classifier."""

    dense = True

    def build_model(self) -> DenseLiquidNet:
        return DenseLiquidNet(self.cfg.backbone, decoder_stride=self.cfg.decoder_stride, **self.model_kwargs())

    def score_map(self, model: nn.Module, images: Tensor, flip: bool = True,
                  gate: float = 0.5) -> tuple[Tensor, Tensor]:
        return model.score_map(images, flip=flip, gate=gate)
