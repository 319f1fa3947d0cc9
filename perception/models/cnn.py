"""A small dilated CNN with BatchNorm: the backbone that learns liquid CAMs from scratch here.

MiT-B0 without pretraining has little inductive bias for 3k images and learns a
coarse, slow CAM; a CNN with BatchNorm learns the same classification in a few
hundred iterations (the perception issue's probe: 93 % train accuracy by iteration
200, 68 / 62 mIoU where MiT-B0 reached 57). A stream is a few pixels wide, so the
net keeps output stride 4 after its stem and grows the receptive field with
dilation instead of downsampling — the map a CAM is read from stays fine.

Stages are built in a loop from tuple configs, as timm builds its models;
:meth:`DilatedCNN.forward_features` returns every stage's map (all at stride 4), so
the classifier and the dense decoder take it exactly as they take MiT. It has no
attention, so the attention-affinity (AFA-style) method cannot use it.
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import Tensor, nn

__all__ = ["DilatedCNN", "ResidualBlock", "cnn_s4"]


def _conv_bn(cin: int, cout: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
    )


class ResidualBlock(nn.Module):
    """Two dilated 3x3 conv-BN layers and a shortcut (a 1x1 projection when the width changes)."""

    def __init__(self, cin: int, cout: int, dilation: int) -> None:
        super().__init__()
        self.conv1 = _conv_bn(cin, cout, dilation=dilation)
        self.conv2 = _conv_bn(cout, cout, dilation=dilation)
        self.act = nn.ReLU(inplace=True)
        self.shortcut = (nn.Identity() if cin == cout else
                         nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout)))

    def forward(self, x: Tensor) -> Tensor:
        y = self.act(self.conv1(x))
        return self.act(self.conv2(y) + self.shortcut(x))


def _per_stage(name: str, value: Sequence[int], n: int) -> tuple[int, ...]:
    value = tuple(value)
    if len(value) != n or any(not isinstance(v, int) or v < 1 for v in value):
        raise ValueError(f"{name} must be {n} positive integers (one per stage), got {value!r}")
    return value


class DilatedCNN(nn.Module):
    """Stem (two stride-2 conv-BN-ReLU: output stride 4), then four stages of residual blocks at that stride,
    dilated ``dilations``. ``embed_dims`` (the stages' widths) is what the heads read, as for MiT.

    ``last_stride`` and ``third_stride`` are MiT's keywords (the stride of its last two stages); they are
    accepted so that one config drives either backbone, and must be 1: this net never downsamples after its stem.
    """

    def __init__(self, embed_dims: Sequence[int] = (32, 48, 64, 64), dilations: Sequence[int] = (1, 2, 4, 8),
                 depths: Sequence[int] = (1, 1, 1, 1), stem_width: int = 16, in_chans: int = 3,
                 last_stride: int = 1, third_stride: int = 1) -> None:
        super().__init__()
        if last_stride != 1 or third_stride != 1:
            raise ValueError(f"the CNN backbone keeps output stride 4 (dilation grows its receptive field): "
                             f"last_stride and third_stride must be 1, got {last_stride!r} and {third_stride!r}")
        self.embed_dims = _per_stage("embed_dims", embed_dims, 4)
        dilations, depths = _per_stage("dilations", dilations, 4), _per_stage("depths", depths, 4)
        self.stem = nn.Sequential(_conv_bn(in_chans, stem_width, stride=2), nn.ReLU(inplace=True),
                                  _conv_bn(stem_width, self.embed_dims[0], stride=2), nn.ReLU(inplace=True))
        self.stages = nn.ModuleList()
        width = self.embed_dims[0]
        for cout, dilation, depth in zip(self.embed_dims, dilations, depths):
            blocks = [ResidualBlock(width if i == 0 else cout, cout, dilation) for i in range(depth)]
            self.stages.append(nn.Sequential(*blocks))
            width = cout
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward_features(self, x: Tensor, return_attn: bool = False) -> list[Tensor]:
        """Every stage's map (B, C_i, H/4, W/4); a CNN has no attention to return."""
        if return_attn:
            raise ValueError("the CNN backbone has no attention maps: the attention-affinity method needs MiT")
        x = self.stem(x)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats

    def forward(self, x: Tensor) -> list[Tensor]:
        return self.forward_features(x)


def cnn_s4(**kwargs) -> DilatedCNN:
    """The default dilated CNN (about 0.2 M parameters, output stride 4); any keyword overrides it."""
    return DilatedCNN(**kwargs)
