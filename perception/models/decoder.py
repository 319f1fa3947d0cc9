"""A light SegFormer-style decoder and the two dense models built on it.

* :class:`LightDecoder` — every stage map projected to ``embed_dim`` channels by a
  1×1 conv, upsampled to the stage-1 grid (1/4), concatenated, fused by a 1×1 conv,
  one liquid logit per pixel. The SegFormer "all-MLP" head, narrowed for a CPU;
  ``decoder_stride=2`` adds a stride-2 skip from the image (the stage-2 head for thin streams).
* :class:`DenseLiquidNet` — MiT + classifier (GMP, bias-free 1×1 conv, as
  :class:`~perception.models.classifier.PourItClassifier`) + decoder + an affinity
  projection of the last blocks' self-attention: the AFA-style model. The fully
  supervised upper bound uses the same class (its classifier and affinity head are
  trained too, but only the decoder's map is used).

``forward`` returns ``(logits, F4)`` like the classifier, so the shared CAM pipeline
(:func:`perception.cam.pipeline.generate_cam`) works on these models unchanged;
``forward_dense`` returns everything.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from perception.models.classifier import PourItClassifier, pooled_logits


class LightDecoder(nn.Module):
    """The SegFormer head at the stage-1 grid (1/4); with ``image_skip``, upsampled to 1/2 and fused with a
    stride-2 conv of the image itself: a stream a few pixels wide is one or two cells of a 1/4 grid, and the
    image's own edges say where inside those cells it is."""

    def __init__(self, in_channels: tuple[int, ...], embed_dim: int = 64, dropout: float = 0.1,
                 image_skip: bool = False, skip_dim: int = 16) -> None:
        super().__init__()
        self.proj = nn.ModuleList(nn.Conv2d(c, embed_dim, 1) for c in in_channels)
        self.fuse = nn.Sequential(
            nn.Conv2d(embed_dim * len(in_channels), embed_dim, 1, bias=False),
            nn.BatchNorm2d(embed_dim),
            nn.ReLU(inplace=True),
        )
        self.dropout = nn.Dropout2d(dropout)
        if image_skip:  # only then: the stride-4 head's state-dict keys stay those of the shipped checkpoints
            self.skip = _conv_bn_relu(3, skip_dim, 3, stride=2)
            self.refine = _conv_bn_relu(embed_dim + skip_dim, embed_dim, 3)
        self.image_skip = image_skip
        self.head = nn.Conv2d(embed_dim, 1, 1)

    def forward(self, feats: list[Tensor], image: Tensor | None = None) -> Tensor:
        """Per-pixel liquid logits (B, H/4, W/4), or (B, H/2, W/2) with the image skip (which needs ``image``)."""
        size = feats[0].shape[-2:]
        ups = [
            F.interpolate(p(f), size=size, mode="bilinear", align_corners=False) if f.shape[-2:] != size else p(f)
            for p, f in zip(self.proj, feats)
        ]
        x = self.dropout(self.fuse(torch.cat(ups, dim=1)))
        if self.image_skip:
            if image is None:
                raise ValueError("the stride-2 decoder needs the input image for its skip branch")
            s = self.skip(image)
            x = F.interpolate(x, size=s.shape[-2:], mode="bilinear", align_corners=False)
            x = self.refine(torch.cat([x, s], dim=1))
        return self.head(x)[:, 0]


def _conv_bn_relu(cin: int, cout: int, k: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


@dataclass
class DenseOutput:
    logits: Tensor  # (B, 1) image-level liquid logit
    f4: Tensor  # (B, C, h, w) stage-4 map
    seg: Tensor  # (B, H/4, W/4) per-pixel liquid logit ((B, H/2, W/2) with decoder_stride 2)
    affinity: Tensor  # (B, N, N) in (0, 1), N = h*w: learned affinity between F4 positions


class DenseLiquidNet(PourItClassifier):
    """The classifier (its ``forward`` and CAM contract unchanged) plus the decoder and affinity head."""

    extra_heads = ("decoder", "attn_proj")  # what a branch from a classifier-only warm-up starts fresh

    def __init__(
        self, backbone: str = "mit_b0", last_stride: int = 1, third_stride: int = 2, embed_dim: int = 64,
        attn_blocks: int = 2, pooling: str = "max", topk_fraction: float = 0.05, decoder_stride: int = 4,
        **backbone_kwargs,
    ) -> None:
        super().__init__(backbone, last_stride, pooling, topk_fraction, third_stride=third_stride, **backbone_kwargs)
        if decoder_stride not in (2, 4):
            raise ValueError(f"decoder_stride must be 2 or 4, got {decoder_stride!r}")
        self.decoder = LightDecoder(tuple(self.encoder.embed_dims), embed_dim, image_skip=decoder_stride == 2)
        attention = getattr(self.encoder.stages[-1][0], "attn", None)  # MiT's; a CNN has none
        self.attn_blocks = attn_blocks
        self.attn_proj = nn.Conv2d(attention.num_heads * attn_blocks, 1, 1) if attention is not None else None

    def forward_dense(self, x: Tensor, with_affinity: bool = True) -> DenseOutput:
        if with_affinity and self.attn_proj is None:
            raise ValueError(f"the {self.backbone_name!r} backbone has no attention: the affinity head (AFA-style) "
                             "needs a MiT backbone")
        if with_affinity:
            feats, attns = self.encoder.forward_features(x, return_attn=True)
            a = torch.cat(attns[-self.attn_blocks :], dim=1)  # (B, heads * blocks, N, N): stage 4 has sr = 1
            affinity = torch.sigmoid(self.attn_proj(a + a.transpose(-1, -2)))[:, 0]
        else:
            feats, affinity = self.encoder.forward_features(x), torch.zeros(())
        f4 = feats[-1]
        logits = pooled_logits(self.classifier, f4, self.pooling, self.topk_fraction)
        return DenseOutput(logits, f4, self.decoder(feats, x), affinity)

    @torch.no_grad()
    def score_map(self, images: Tensor, flip: bool = True, gate: float = 0.5) -> tuple[Tensor, Tensor]:
        """Liquid probability map (B, H, W) from the decoder, flip-averaged, zero where the classifier's liquid
        probability is at most ``gate`` (half the frames of a pour have no liquid: an ungated head paints its
        noise on some of them; 0: no gate, every frame decoded); and the classifier's liquid probability (B,).

        The classifier reads the encoder alone, so the gate is known before the decoder runs: a frame it turns
        off is not decoded at all (the decoder is about half the step), and its map is the zero it would have
        been multiplied to. Each frame is decoded on its own features (BatchNorm is per-sample in eval mode), so
        the result is :meth:`liquid_probability` times the gate, to float rounding."""
        if not 0.0 <= gate < 1.0:
            raise ValueError(f"gate must be in [0, 1), got {gate!r}")
        n = images.shape[0]
        x, feats, cls = self._encode(images, flip)
        on = (cls > gate).nonzero()[:, 0]
        if gate == 0.0 or len(on) == n:  # ungated, or every frame on: no gather, the maps keep their layout
            return self._decode(feats, x, images.shape[-2:], flip), cls
        prob = images.new_zeros((n, *images.shape[-2:]))
        if len(on):
            rows = torch.cat([on, on + n]) if flip else on
            prob[on] = self._decode([f[rows] for f in feats], x[rows], images.shape[-2:], flip)
        return prob, cls

    def liquid_probability(self, images: Tensor, flip: bool = True) -> tuple[Tensor, Tensor]:
        """The decoder's liquid probability (B, H, W), flip-averaged and not gated, and the classifier's (B,): what
        :meth:`score_map` gates, and what a next self-training round gates by the image-level label instead."""
        x, feats, cls = self._encode(images, flip)
        return self._decode(feats, x, images.shape[-2:], flip), cls

    def _encode(self, images: Tensor, flip: bool) -> tuple[Tensor, list[Tensor], Tensor]:
        """The batch the encoder saw (the flips stacked after the frames), its feature maps, and the classifier's
        liquid probability per frame (flip-averaged)."""
        n = images.shape[0]
        x = torch.cat([images, images.flip(-1)]) if flip else images
        feats = self.encoder.forward_features(x)
        cls = torch.sigmoid(pooled_logits(self.classifier, feats[-1], self.pooling, self.topk_fraction).reshape(-1))
        return x, feats, (cls[:n] + cls[n:]) / 2 if flip else cls

    def _decode(self, feats: list[Tensor], x: Tensor, size: torch.Size, flip: bool) -> Tensor:
        """The decoder's probability at ``size`` for frames stacked as :meth:`_encode` stacks them."""
        seg = self.decoder(feats, x)
        prob = torch.sigmoid(F.interpolate(seg[:, None], size=size, mode="bilinear", align_corners=False)[:, 0])
        if flip:
            n = prob.shape[0] // 2
            prob = (prob[:n] + prob[n:].flip(-1)) / 2
        return prob

    def param_groups(self, lr_backbone: float, lr_head: float, weight_decay: float = 0.01) -> list[dict]:
        heads = list(self.classifier.parameters()) + list(self.decoder.parameters())
        if self.attn_proj is not None:
            heads += list(self.attn_proj.parameters())
        return [
            {"params": list(self.encoder.parameters()), "lr": lr_backbone, "weight_decay": weight_decay,
             "name": "backbone"},
            {"params": heads, "lr": lr_head, "weight_decay": weight_decay, "name": "head"},
        ]
