"""Inference-only rewrites of a trained model: the same function, a faster CPU step.

The perception step runs the model once per control step (one frame and its flip), so
its speed decides the closed loop's. Two rewrites change no output beyond float
rounding. Side by side in one process (a probe over 30 test_seen frames, 2 threads, the reference
machine), the shipped stage-2 CNN's step went 20.9 ms → 19.4 (folded) → 13.8 (and channels-last).

* :func:`fold_batchnorm` — BatchNorm into the convolution before it (below).
* channels-last weights (:func:`optimise_for_inference`): oneDNN's convolutions run
  natively in NHWC, so the feature maps stay in one layout from conv to conv instead
  of being reordered around every upsample and concatenation of the decoder.

In eval mode a BatchNorm is a fixed per-channel affine map, so a ``Conv2d`` followed
by it equals one ``Conv2d`` with rescaled weights and a bias. The CNN backbone and
the stage-2 decoder are built of ``Sequential(Conv2d, BatchNorm2d, ...)`` pairs; at
batch 2 (one frame and its flip) on a CPU each BatchNorm is a separate pass over the
feature map, so folding them saves memory traffic without changing what the model
computes (up to float rounding). Only the segmenter rewrites its model: a training model
keeps its BatchNorms, and a rewritten model is not meant to be trained or saved as a checkpoint.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

__all__ = ["fold_batchnorm", "optimise_for_inference"]


def fold_batchnorm(model: nn.Module) -> int:
    """Fold every ``BatchNorm2d`` that directly follows a ``Conv2d`` inside an ``nn.Sequential`` into that conv
    (in place; the BatchNorm becomes ``nn.Identity``). ``model`` must be in eval mode, since only then is a
    BatchNorm a fixed affine map. Returns the number of BatchNorms folded."""
    if model.training:
        raise ValueError("fold_batchnorm needs a model in eval mode (call model.eval() first): a training "
                         "BatchNorm normalises by the batch's statistics, which cannot be folded")
    folded = 0
    for seq in [m for m in model.modules() if isinstance(m, nn.Sequential)]:
        for i in range(len(seq) - 1):
            conv, bn = seq[i], seq[i + 1]
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d) and bn.track_running_stats:
                seq[i], seq[i + 1] = fuse_conv_bn_eval(conv, bn), nn.Identity()
                folded += 1
    return folded


def optimise_for_inference(model: nn.Module) -> nn.Module:
    """``model`` (in eval mode) with its BatchNorms folded and its weights channels-last, in place; returned."""
    fold_batchnorm(model)
    return model.to(memory_format=torch.channels_last)
