"""Plain CAM (the paper's CAM baseline): the PourIt! classifier trained with the classification loss alone.

``use_pos``/``use_neg``/``contrast_*`` in the config have no effect here: there is no contrast to switch;
``flip_equivariance`` / ``scale_equivariance`` / ``erase_weight`` > 0 add those regularisers.
"""

from __future__ import annotations

from torch import Tensor, nn

from perception.methods.base import CamMethod
from perception.models.classifier import classification_loss


class PlainCam(CamMethod):
    """CAM, no feature contrast."""

    def losses(self, model: nn.Module, batch: dict, step: int) -> tuple[Tensor, Tensor, dict[str, Tensor]]:
        logits, _, terms = self.forward_train(model, batch["image"], batch["label"], step)
        l_cls = classification_loss(logits, batch["label"])
        if not terms:
            return l_cls, logits, self.parts(l_cls)
        return l_cls + sum(terms.values()), logits, self.parts(l_cls, **terms)
