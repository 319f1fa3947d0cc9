"""Stage 2: self-training a dense head on a frozen CAM teacher's refined pseudo labels, on top of any CAM method.

Weakly supervised segmentation gets most of its quality from this step (the perception issue's cause 2). Per batch,
on the very augmented images the student sees:

1. the teacher's CAM of each image itself, gated by its image-level label (:class:`~perception.methods.teacher.Teacher`,
   eval mode, no gradient) — a negative image is all background;
2. PAR refinement (:func:`perception.cam.refinement.refine_cam`), which snaps the map to colour edges: at
   ``par_resolution`` with colour scale ``par_colour_scale`` (AFA's 0.5 and 0.3 by default; the CNN recipe's 0.15
   stops the diffusion at a stream's edge, where 0.3 spreads a thin stream into the background around it);
3. pseudo labels with an ignore band (:func:`perception.cam.refinement.pseudo_labels`, ``pseudo_low``/``pseudo_high``),
   and, with ``body_background`` > 0, background inside the source's estimated body (the liquid a source holds is
   no stream; :mod:`perception.geometry.body`, pose metadata the robot has);
4. the student, a :class:`~perception.models.decoder.DenseLiquidNet` on the same backbone (``decoder_stride`` 2 adds an
   image skip for thin streams), trained with BCE + soft Dice on the confident pixels and BCE on the labels (its
   classifier gates the map at inference, as the other dense methods' do).

Pseudo labels come only from an image's own CAM and label: the pixel-aligned empty twin is never compared with the
positive pixel by pixel (docs/evaluation.md). ``pourit_st`` takes a PourIt! teacher and ``cam_st`` a plain-CAM one,
so the two rows compare like for like; :class:`SelfTraining` itself takes any CAM method. AFA-style keeps its own
second stage.
A further round takes the previous round's student of the same method as its teacher (``teacher_checkpoint`` a
``pourit_st`` model.pt for ``pourit_st``): its label-gated liquid probability replaces the CAM in step 1.
"""

from __future__ import annotations

from typing import ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from perception.cam.refinement import IGNORE, PixelAdaptiveRefinement, masked_bce, pseudo_labels, refine_cam
from perception.methods.base import CamMethod, DenseMethod
from perception.methods.cam import PlainCam
from perception.methods.pourit import PourIt
from perception.methods.supervised import soft_dice_loss
from perception.methods.teacher import Teacher, init_from_teacher, load_teacher
from perception.models.classifier import classification_loss
from perception.training.config import TrainConfig

__all__ = ["SelfTraining", "PourItSelfTraining", "CamSelfTraining"]


class SelfTraining(DenseMethod):
    """A dense student on any CAM teacher's refined pseudo labels."""

    uses_teacher = True
    teacher_class: ClassVar[type[CamMethod]] = CamMethod  # the stage-1 methods this row accepts as its teacher

    def __init__(self, cfg: TrainConfig) -> None:
        super().__init__(cfg)
        if cfg.teacher_checkpoint is None:
            raise ValueError(f"method {cfg.method!r} is stage 2: set config teacher_checkpoint to the model.pt of a "
                             f"trained {self.teacher_class.__name__} run")
        # no parameters: part of the method, not of the saved model
        self.par = PixelAdaptiveRefinement(w_rgb=cfg.par_colour_scale)
        self.teacher: Teacher | None = None  # loaded by prepare(): inference never needs it

    def prepare(self, model: nn.Module) -> None:
        self.teacher = load_teacher(self.cfg, self.teacher_class, next_round_of=type(self))
        if self.cfg.student_init == "teacher":
            init_from_teacher(model, self.teacher)

    def to(self, device: torch.device | str) -> SelfTraining:
        self.par.to(device)
        if self.teacher is not None:
            self.teacher.to(device)
        return self

    @torch.no_grad()
    def targets(self, images: Tensor, labels: Tensor, source_body: Tensor | None = None) -> Tensor:
        """(B, H, W) pseudo labels: 1 liquid, 0 background, IGNORE in the band, of each image from its own CAM;
        background inside ``source_body`` ((B, H, W) bool, the estimated source body) when given."""
        if self.teacher is None:
            raise RuntimeError(f"method {self.cfg.method!r} has no teacher yet: call prepare(model) first "
                               "(the training loop does)")
        cam = self.teacher.cam(images, labels)
        refined = refine_cam(self.par, images, cam, labels.reshape(-1) > 0.5, self.cfg.par_resolution)
        target = pseudo_labels(refined, labels, self.cfg.pseudo_low, self.cfg.pseudo_high)
        return target if source_body is None else target.masked_fill(source_body.to(target.device), 0)

    def _source_body(self, batch: dict) -> Tensor | None:
        """The batch's source-body masks when the config asks for them (the dataset draws them with the crop)."""
        if not self.cfg.body_background:
            return None
        if "source_body" not in batch:
            raise ValueError(f"config body_background {self.cfg.body_background!r} needs the batch's 'source_body' "
                             "masks: build the train set with LiquidClassificationDataset(source_body=...)")
        return batch["source_body"]

    def batch_targets(self, batch: dict) -> dict[str, Tensor]:
        """The pseudo labels, made while the student trains on the previous batch (the teacher and PAR are
        deterministic and frozen)."""
        return {"pseudo_target": self.targets(batch["image"], batch["label"], self._source_body(batch))}

    def losses(self, model: nn.Module, batch: dict, step: int) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        images, labels = batch["image"], batch["label"]
        target = (batch["pseudo_target"] if "pseudo_target" in batch
                  else self.targets(images, labels, self._source_body(batch)))
        out = model.forward_dense(images, with_affinity=False)
        l_cls = classification_loss(out.logits, labels)
        seg = F.interpolate(out.seg[:, None], size=images.shape[-2:], mode="bilinear", align_corners=False)[:, 0]
        l_seg = masked_bce(seg, target) + soft_dice_loss(seg, target)
        pos = target[labels.reshape(-1) > 0.5]  # how the pseudo labels look, for tuning the band on validation
        liquid = (pos == 1).float().mean() if pos.numel() else torch.zeros(())
        ignored = (target == IGNORE).float().mean()
        return l_cls + l_seg, out.logits, self.parts(l_cls, l_seg=l_seg, pseudo_liquid=liquid, pseudo_ignored=ignored)


class PourItSelfTraining(SelfTraining):
    """PourIt! (CAM + feature contrast), then stage 2."""

    teacher_class = PourIt


class CamSelfTraining(SelfTraining):
    """Plain CAM, then stage 2."""

    teacher_class = PlainCam
