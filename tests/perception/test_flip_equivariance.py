"""The flip-equivariance term on the CAM: what it measures, how CAM methods add it, who refuses it."""

from __future__ import annotations

import json

import pytest
import torch

from perception.losses import flip_equivariance_loss
from perception.methods.loader import make_method
from perception.train import TrainConfig, train

SMALL = dict(backbone="cnn_s4", third_stride=1, image_size=64, batch_size=4, warmup_iterations=1, threads=1)


def test_the_term_is_zero_for_an_equivariant_map_and_ignores_negatives():
    g = torch.Generator().manual_seed(0)
    cam = torch.rand(3, 8, 8, generator=g, requires_grad=True)
    labels = torch.tensor([1.0, 1.0, 0.0])
    with torch.no_grad():
        assert float(flip_equivariance_loss(cam, cam.flip(-1), labels)) == pytest.approx(0.0, abs=1e-6)
        assert float(flip_equivariance_loss(cam, 3.0 * cam.flip(-1) + 1.0, labels)) == pytest.approx(0.0, abs=1e-5)
    shifted = cam.roll(2, dims=-1)  # a map that does not move with the image
    loss = flip_equivariance_loss(cam, shifted, labels)
    assert float(loss.detach()) > 0.05
    loss.backward()
    assert cam.grad is not None and cam.grad[:2].abs().sum() > 0 and cam.grad[2].abs().sum() == 0
    assert float(flip_equivariance_loss(cam, shifted, torch.zeros(3)).detach()) == 0.0  # no positive: no term
    with pytest.raises(ValueError, match="one shape"):
        flip_equivariance_loss(cam, cam[:, :4], labels)


@pytest.mark.parametrize("name", ["pourit", "cam"])
def test_cam_methods_add_the_weighted_term_and_log_it(name):
    batch = {"image": torch.randn(4, 3, 64, 64, generator=torch.Generator().manual_seed(1)),
             "label": torch.tensor([1.0, 0.0, 1.0, 0.0])}
    torch.manual_seed(0)
    off = make_method(TrainConfig(method=name, **SMALL))
    model = off.build_model().eval()  # BatchNorm on running statistics: the logits below are comparable
    _, logits_off, parts_off = off.losses(model, batch, step=0)
    assert "l_eq" not in parts_off  # off: the log is what it always was
    on = make_method(TrainConfig(method=name, flip_equivariance=0.5, **SMALL))
    loss, logits, parts = on.losses(model, batch, step=0)
    parts = {k: float(v.detach()) for k, v in parts.items()}
    assert parts["l_eq"] > 0 and logits.shape == (4, 1)
    assert float(loss.detach()) == pytest.approx(parts["l_cls"] + 0.5 * parts["l_eq"], rel=1e-5)
    torch.testing.assert_close(logits, logits_off, atol=1e-4, rtol=1e-4)  # the batch's own logits, not the mirror's
    loss.backward()


def test_methods_without_a_cam_score_map_refuse_the_term():
    for name in ("supervised", "afa"):
        with pytest.raises(ValueError, match=f"flip_equivariance 0.1.*{name}.*no CAM"):
            make_method(TrainConfig(method=name, backbone="mit_b0", flip_equivariance=0.1))
    with pytest.raises(ValueError, match="flip_equivariance.*-1"):
        TrainConfig(flip_equivariance=-1.0)


def test_a_cnn_cam_trains_with_the_term(small_dataset, tmp_path):
    cfg = TrainConfig(method="cam", flip_equivariance=1.0, iterations=3, lr_warmup_iterations=1, eval_every=3,
                      eval_images=4, roi=True, **{**SMALL, "image_size": 48})
    run = train(cfg, small_dataset, tmp_path / "run", progress=False).parent
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert all(r["l_eq"] > 0 and r["loss"] == pytest.approx(r["l_cls"] + r["l_eq"], rel=1e-5) for r in log)
