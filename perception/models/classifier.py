"""The PourIt! liquid/no-liquid classifier whose 1x1 conv weight doubles as the CAM weight."""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import torch.nn.functional as F
from torch import Tensor, nn

from perception.models.cnn import DilatedCNN, cnn_s4
from perception.models.mit import MixVisionTransformer, mit_b0, mit_b1

# every backbone: forward_features(x) -> four stage maps, embed_dims their widths
BACKBONES: dict[str, Callable[..., MixVisionTransformer | DilatedCNN]] = {
    "mit_b0": mit_b0, "mit_b1": mit_b1, "cnn_s4": cnn_s4}
POOLINGS = ("max", "topk")


class PourItClassifier(nn.Module):
    """MiT -> stage-4 map F4 -> global max pool -> bias-free 1x1 conv -> one logit.

    Max pooling (as in the reference code) lets a thin stream, a few percent of the
    image, decide the label; average pooling would dilute it. No bias, so that the CAM
    ``ReLU(w * F4)`` is the score map behind the logit. ``pooling="topk"`` instead
    averages the ``topk_fraction`` highest scores of that map: still dominated by the
    stream, but the gradient reaches k positions per image instead of one per channel,
    which matters when training from scratch.

    F4's stride is 32 with the MiT default strides, 16 with ``last_stride=1`` and 8 with
    ``last_stride=1`` and ``third_stride=1`` (a backbone keyword): the shipped models' 1/8.
    """

    extra_heads: ClassVar[tuple[str, ...]] = ()  # modules a subclass adds (new when branching from a classifier)

    def __init__(self, backbone: str = "mit_b0", last_stride: int = 1, pooling: str = "max",
                 topk_fraction: float = 0.05, **backbone_kwargs) -> None:
        super().__init__()
        if backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {backbone!r}; choose one of {sorted(BACKBONES)}")
        check_pooling(pooling, topk_fraction)
        self.pooling, self.topk_fraction = pooling, topk_fraction
        self.backbone_name = backbone
        self.encoder = BACKBONES[backbone](last_stride=last_stride, **backbone_kwargs)
        self.classifier = nn.Conv2d(self.encoder.embed_dims[-1], 1, 1, bias=False)

    def forward(self, x: Tensor, return_all: bool = False
                ) -> tuple[Tensor, Tensor] | tuple[Tensor, Tensor, list[Tensor]]:
        """Return logits (B, 1) and F4 (B, C, h, w), at the backbone's output stride [and all four stage maps]."""
        feats = self.encoder.forward_features(x)
        f4 = feats[-1]
        logits = pooled_logits(self.classifier, f4, self.pooling, self.topk_fraction)
        return (logits, f4, feats) if return_all else (logits, f4)

    def param_groups(self, lr_backbone: float = 6e-5, lr_head: float = 6e-4,
                     weight_decay: float = 0.01) -> list[dict]:
        """AdamW groups: the head learns 10x faster than the encoder (reference schedule)."""
        return [
            {"params": list(self.encoder.parameters()), "lr": lr_backbone,
             "weight_decay": weight_decay, "name": "backbone"},
            {"params": list(self.classifier.parameters()), "lr": lr_head,
             "weight_decay": weight_decay, "name": "head"},
        ]


def pooled_logits(classifier: nn.Conv2d, f4: Tensor, pooling: str = "max", topk_fraction: float = 0.05) -> Tensor:
    """Image logits (B, 1): GMP then the 1x1 conv, or the mean of the top-k scores of the score map."""
    if pooling == "max":
        return classifier(F.adaptive_max_pool2d(f4, 1)).flatten(1)
    if pooling != "topk":
        raise ValueError(f"unknown pooling {pooling!r}; expected one of {POOLINGS}")
    scores = classifier(f4).flatten(1)
    k = max(1, round(topk_fraction * scores.shape[1]))
    return scores.topk(k, dim=1).values.mean(dim=1, keepdim=True)


def check_pooling(pooling: str, topk_fraction: float) -> None:
    if pooling not in POOLINGS:
        raise ValueError(f"unknown pooling {pooling!r}; expected one of {POOLINGS}")
    if not 0.0 < topk_fraction <= 1.0:
        raise ValueError(f"topk_fraction must be in (0, 1], got {topk_fraction!r}")


def classification_loss(logits: Tensor, labels: Tensor) -> Tensor:
    """BCE-with-logits; labels may be (B,) or (B, 1), any numeric dtype."""
    return F.binary_cross_entropy_with_logits(logits.reshape(-1),
                                              labels.reshape(-1).to(logits.dtype))
