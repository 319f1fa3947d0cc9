"""The inference rewrites (BatchNorm folded, channels-last weights): the same function, and only in eval mode."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from perception.geometry.roi import Box
from perception.models.decoder import DenseLiquidNet
from perception.models.inference import fold_batchnorm
from perception.registry import shipped_checkpoint
from perception.segmenter import LearnedSegmenter


def _cnn_net() -> DenseLiquidNet:
    torch.manual_seed(0)
    net = DenseLiquidNet("cnn_s4", third_stride=1, pooling="topk", decoder_stride=2)
    for m in net.modules():  # BatchNorms that are not the identity, as after training
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    return net.eval()


def test_folding_keeps_the_dense_models_output_and_removes_every_batchnorm():
    net, x = _cnn_net(), torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        before = net.forward_dense(x, with_affinity=False)
        n = fold_batchnorm(net)
        after = net.forward_dense(x, with_affinity=False)
    assert n > 0 and not any(isinstance(m, nn.BatchNorm2d) for m in net.modules())
    assert torch.allclose(before.seg, after.seg, atol=1e-4) and torch.allclose(before.logits, after.logits, atol=1e-4)


def test_folding_a_training_model_is_refused():
    with pytest.raises(ValueError, match="eval mode"):
        fold_batchnorm(_cnn_net().train())


@pytest.mark.parametrize("name", ["pourit", "supervised", "pourit-mitb0"])  # stage-2 CNN, CNN, MiT-B0
def test_the_segmenter_optimises_the_shipped_checkpoints_without_changing_their_maps(name):
    rgb = np.random.default_rng(0).integers(0, 256, (256, 256, 3), dtype=np.uint8)
    box = Box(40, 40, 140)
    folded = LearnedSegmenter(shipped_checkpoint(name)).predict(rgb, box=box)
    plain = LearnedSegmenter(shipped_checkpoint(name), optimise=False).predict(rgb, box=box)
    assert np.abs(folded.cam - plain.cam).max() < 1e-4 and abs(folded.score - plain.score) < 1e-5


def test_the_gated_score_map_skips_no_frame_it_keeps_and_keeps_none_it_gates_off():
    """score_map decodes only the frames the classifier turns on; the maps must be liquid_probability × gate."""
    net, x = _cnn_net(), torch.randn(6, 3, 64, 64)
    with torch.no_grad():
        ungated, cls = net.liquid_probability(x)
        logit = torch.logit(cls)  # shift the classifier so that the batch straddles its 0.5 gate
        net.classifier.bias = nn.Parameter(-logit.median().reshape(1))
        ungated, cls = net.liquid_probability(x)
        gated, gated_cls = net.score_map(x)
    on = cls > 0.5
    assert 0 < int(on.sum()) < len(on), "the test needs a batch with frames on both sides of the gate"
    assert torch.equal(cls, gated_cls)
    assert torch.allclose(gated, ungated * on[:, None, None], atol=1e-6)
    assert (gated[~on] == 0).all() and (gated[on] > 0).all()


def test_gate_zero_decodes_every_frame_and_a_higher_gate_turns_more_off():
    """gate=0 is the ungated map (liquid_probability itself, even on frames the classifier calls dry); the frames a
    gate keeps are those whose probability is above it."""
    net, x = _cnn_net(), torch.randn(6, 3, 64, 64)
    with torch.no_grad():
        logit = torch.logit(net.liquid_probability(x)[1])
        net.classifier.bias = nn.Parameter(-logit.median().reshape(1))  # straddle 0.5
        ungated, cls = net.liquid_probability(x)
        open_map, _ = net.score_map(x, gate=0.0)
        high, _ = net.score_map(x, gate=0.9)
    assert int((cls <= 0.5).sum()) > 0, "the test needs frames the 0.5 gate turns off"
    assert torch.allclose(open_map, ungated, atol=1e-6)
    assert torch.allclose(high, ungated * (cls > 0.9)[:, None, None], atol=1e-6)
    with pytest.raises(ValueError, match="gate"):
        net.score_map(x, gate=1.0)


def test_the_shipped_pourit_is_read_ungated_and_the_others_at_their_classifier():
    from perception.factory import make_perception

    assert make_perception("pourit").gate == 0.0 and make_perception("cam").gate == 0.5
    assert make_perception("pourit", gate=0.5).gate == 0.5  # the caller's keyword wins
    with pytest.raises(ValueError, match="gate"):
        LearnedSegmenter(shipped_checkpoint("pourit"), gate=1.0)
    rgb = np.zeros((256, 256, 3), dtype=np.uint8)  # a black frame: the classifier calls it dry
    box = Box(40, 40, 140)
    gated = LearnedSegmenter(shipped_checkpoint("pourit")).predict(rgb, box=box)
    ungated = LearnedSegmenter(shipped_checkpoint("pourit"), gate=0.0).predict(rgb, box=box)
    assert gated.score < 0.5 and abs(gated.score - ungated.score) < 1e-6
    assert not gated.cam.any() and ungated.cam.any()  # gated off: zero; read ungated: the decoder's own map
