"""Class activation maps for the PourIt! classifier.

One shared pipeline (scales -> flip -> upsample -> min-max normalise -> gate) in the
style of pytorch-grad-cam, with the per-method piece (``cam_fn``: features and classifier
weight to a raw map) passed in. A CAM method (:class:`perception.methods.base.CamMethod`)
passes its ``cam_fn`` here for its score map (PourIt! also builds the CAM that picks its
contrast's foreground with it), so a refined CAM is a method that swaps only that piece.
The shipped ``pourit`` and ``cam`` methods use :func:`cam_from_features`; the dense
methods (``afa``, ``supervised``) score with their decoder instead.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["cam_from_features", "generate_cam", "normalise_cam", "gate_cam", "cam_to_mask"]

NORM_EPS = 1e-5
GATES = ("pred", "label", None)
CamFn = Callable[[Tensor, Tensor], Tensor]


def cam_from_features(f4: Tensor, weight: Tensor, size: tuple[int, int] | None = None) -> Tensor:
    """ReLU(conv(F4, w)) -> (B, h, w), bilinearly resized to ``size`` if given.

    ReLU drops evidence *against* liquid: the map should show where liquid is, not where
    it is not.
    """
    if f4.ndim != 4:
        raise ValueError(f"F4 must be (B, C, H, W), got shape {tuple(f4.shape)}")
    if weight.ndim == 2:
        weight = weight[:, :, None, None]
    if weight.shape[:2] != (1, f4.shape[1]):
        raise ValueError(f"weight shape {tuple(weight.shape)} does not fit F4 with "
                         f"{f4.shape[1]} channels and one class")
    cam = F.relu(F.conv2d(f4, weight))
    if size is not None:
        cam = F.interpolate(cam, size=size, mode="bilinear", align_corners=False)
    return cam[:, 0]


def normalise_cam(cam: Tensor, eps: float = NORM_EPS) -> Tensor:
    """Per-image min-max to [0, 1); ``eps`` keeps a flat (all-zero) map at zero, not NaN."""
    flat = cam.flatten(1)
    lo = flat.min(dim=1).values[:, None, None]
    hi = flat.max(dim=1).values[:, None, None]
    return (cam - lo) / (hi - lo + eps)


def gate_cam(cam: Tensor, positive: Tensor) -> Tensor:
    """Zero the CAMs of negative images: min-max would otherwise stretch noise to full range."""
    return cam * positive.reshape(-1, 1, 1).to(cam.dtype)


def _classifier_weight(model: nn.Module) -> Tensor:
    clf = getattr(model, "classifier", None)
    if clf is None or not hasattr(clf, "weight"):
        raise ValueError(f"{type(model).__name__} has no `classifier.weight` to build a CAM from")
    return clf.weight


@torch.no_grad()
def generate_cam(model: nn.Module, images: Tensor, scales: Sequence[float] = (1.0,),
                 flip: bool = True, gate: str | None = "pred", labels: Tensor | None = None,
                 cam_fn: CamFn = cam_from_features, threshold: float = 0.5) -> tuple[Tensor, Tensor]:
    """CAM (B, H, W) in [0, 1] and liquid probability (B,) for ``images`` (B, 3, H, W).

    Per scale: the CAM of the image and of its mirror (mirrored back) are upsampled to the
    input and max-combined; scales are summed; then normalise and gate by ``labels``
    (``gate="label"``, training pseudo-labels), by sigmoid(logit) > ``threshold`` (``"pred"``,
    inference) or not at all (``None``). The probability is the mean over all passes.
    The caller chooses train/eval mode.
    """
    if gate not in GATES:
        raise ValueError(f"gate must be one of {GATES}, got {gate!r}")
    if gate == "label" and labels is None:
        raise ValueError("gate='label' needs labels")
    if not scales or any(s <= 0 for s in scales):
        raise ValueError(f"scales must be a non-empty sequence of positive numbers, got {scales!r}")
    if images.ndim != 4:
        raise ValueError(f"images must be (B, 3, H, W), got shape {tuple(images.shape)}")
    size = tuple(images.shape[-2:])
    weight = _classifier_weight(model)
    cam_sum = images.new_zeros((images.shape[0],) + size)
    probs = []
    for s in scales:
        x = images if s == 1.0 else F.interpolate(
            images, size=(round(size[0] * s), round(size[1] * s)), mode="bilinear",
            align_corners=False)
        n = x.shape[0]
        if flip:  # one forward pass over image and mirror: half the per-call overhead
            x = torch.cat([x, x.flip(-1)])
        logits, f4 = model(x)[:2]
        cam = _upsampled(cam_fn, f4, weight, size)
        p = torch.sigmoid(logits.reshape(-1))
        probs.append(p[:n])
        if flip:
            cam = torch.maximum(cam[:n], cam[n:].flip(-1))
            probs.append(p[n:])
        cam_sum += cam
    cam = normalise_cam(cam_sum)
    prob = torch.stack(probs).mean(0)
    if gate == "label":
        cam = gate_cam(cam, labels.reshape(-1) > 0.5)
    elif gate == "pred":
        cam = gate_cam(cam, prob > threshold)
    return cam, prob


def _upsampled(cam_fn: CamFn, f4: Tensor, weight: Tensor, size: tuple[int, int]) -> Tensor:
    cam = cam_fn(f4, weight)
    return F.interpolate(cam[:, None], size=size, mode="bilinear", align_corners=False)[:, 0]


def cam_to_mask(cam: Tensor, sigma: float) -> Tensor:
    """Liquid mask A >= sigma (the paper evaluates sigma = 0.5 and 0.7)."""
    if not 0.0 <= sigma <= 1.0:
        raise ValueError(f"sigma must be in [0, 1], got {sigma!r}")
    return cam >= sigma
