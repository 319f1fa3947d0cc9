"""The dilated CNN backbone: MiT's contract (four stage maps, embed_dims), stride 4, every method but AFA on it."""

from __future__ import annotations

import pytest
import torch

from perception.methods.loader import make_method
from perception.models.classifier import PourItClassifier
from perception.models.cnn import DilatedCNN, cnn_s4
from perception.training.config import TrainConfig


def test_the_cnn_keeps_stride_4_and_returns_four_stage_maps():
    net = cnn_s4().eval()
    feats = net.forward_features(torch.zeros(2, 3, 64, 96))
    assert [tuple(f.shape) for f in feats] == [(2, c, 16, 24) for c in net.embed_dims]
    assert sum(p.numel() for p in net.parameters()) < 400_000  # a small net: fast at 30 Hz on a CPU core
    assert cnn_s4(embed_dims=(8, 8, 16, 16)).embed_dims == (8, 8, 16, 16)  # keywords win


def test_bad_cnn_settings_are_named():
    with pytest.raises(ValueError, match="output stride 4.*got 2"):
        DilatedCNN(last_stride=2)
    with pytest.raises(ValueError, match="dilations must be 4 positive integers"):
        DilatedCNN(dilations=(1, 2, 4))
    with pytest.raises(ValueError, match="no attention"):
        cnn_s4().forward_features(torch.zeros(1, 3, 32, 32), return_attn=True)


@pytest.mark.parametrize("method", ["pourit", "cam", "supervised"])
def test_every_method_but_afa_builds_and_steps_on_the_cnn(method):
    cfg = TrainConfig(method=method, backbone="cnn_s4", third_stride=1, image_size=64, batch_size=2, iterations=2,
                      warmup_iterations=0)
    m = make_method(cfg)
    model = m.build_model()
    images = torch.randn(4, 3, 64, 64)
    batch = {"image": images, "label": torch.tensor([1.0, 1.0, 0.0, 0.0]), "pair": torch.tensor([0, 1, 0, 1]),
             "mask": torch.zeros(4, 64, 64, dtype=torch.long)}
    model.train()
    loss, logits, _ = m.losses(model, batch, step=1)
    loss.backward()
    assert torch.isfinite(loss) and logits.shape == (4, 1)
    model.eval()
    score, prob = m.score_map(model, images[:1])
    assert score.shape == (1, 64, 64) and prob.shape == (1,)


def test_afa_needs_mit_attention():
    with pytest.raises(ValueError, match="attention.*cnn_s4"):
        make_method(TrainConfig(method="afa", backbone="cnn_s4", third_stride=1))
    assert isinstance(make_method(TrainConfig(method="cam", backbone="cnn_s4", third_stride=1)).build_model(),
                      PourItClassifier)


@pytest.mark.parametrize("method", ["pourit", "cam", "supervised"])
def test_every_method_but_afa_trains_on_the_cnn_through_the_loop(method, small_dataset, tmp_path):
    import json

    import numpy as np

    from perception.geometry.roi import Box
    from perception.segmenter import LearnedSegmenter
    from perception.training.loop import train

    cfg = TrainConfig(method=method, backbone="cnn_s4", third_stride=1, image_size=48, roi=True, batch_size=4,
                      iterations=3, warmup_iterations=1, lr_warmup_iterations=1, eval_every=3, eval_images=4)
    ckpt = train(cfg, small_dataset, tmp_path / method, progress=False)
    log = [json.loads(line) for line in (ckpt.parent / "log.jsonl").read_text().splitlines()]
    assert len(log) == 3 and all(np.isfinite(r["loss"]) for r in log) and "val_mIoU" in log[-1]
    res = LearnedSegmenter(ckpt).predict(np.zeros((256, 256, 3), np.uint8), box=Box(20, 20, 100))
    assert res.cam.shape == (256, 256)


def test_the_cnn_recipe_configs_parse_and_build():
    from perception.training.config import STAGE_CONFIGS

    names = {p.name for p in STAGE_CONFIGS.glob("*_cnn.json")}
    stages = {"pourit_cnn.json", "cam_cnn.json", "pourit_st_cnn.json", "pourit_st_round4_cnn.json", "cam_st_cnn.json",
              "cam_st_round4_cnn.json", "supervised_cnn.json"}
    assert stages | {"base_cnn.json", "stage2_cnn.json"} <= names  # the stages, and the settings they share
    for name in sorted(names):
        cfg = TrainConfig.from_file(STAGE_CONFIGS / name)
        assert cfg.backbone == "cnn_s4" and cfg.select == "best_validation" and cfg.shared_pair_augment, name
        make_method(cfg).build_model()  # a stage-2 method reads its teacher only when training starts


def test_the_fourth_round_configs_differ_from_the_rounds_before_only_by_full_resolution_par():
    import dataclasses

    from perception.training.config import STAGE_CONFIGS

    for method in ("pourit_st", "cam_st"):
        earlier = TrainConfig.from_file(STAGE_CONFIGS / f"{method}_cnn.json")
        fourth = TrainConfig.from_file(STAGE_CONFIGS / f"{method}_round4_cnn.json")
        assert earlier.par_resolution == 0.5 and fourth.par_resolution == 1.0
        assert dataclasses.replace(fourth, par_resolution=0.5) == earlier, method


def test_config_dilations_reach_the_cnn_and_are_refused_elsewhere():
    cfg = TrainConfig.from_dict({"method": "cam", "backbone": "cnn_s4", "third_stride": 1, "dilations": [1, 2, 3, 5]})
    assert cfg.dilations == (1, 2, 3, 5)  # a JSON list is kept as a tuple (the config stays hashable)
    model = make_method(cfg).build_model()
    assert [stage[0].conv1[0].dilation for stage in model.encoder.stages] == [(1, 1), (2, 2), (3, 3), (5, 5)]
    dense = make_method(TrainConfig(method="supervised", backbone="cnn_s4", third_stride=1,
                                    dilations=(1, 1, 2, 2))).build_model()
    assert [stage[0].conv1[0].dilation[0] for stage in dense.encoder.stages] == [1, 1, 2, 2]
    with pytest.raises(ValueError, match=r"dilations must be 4 positive integers.*\[1, 2, 0, 5\]"):
        TrainConfig(backbone="cnn_s4", third_stride=1, dilations=[1, 2, 0, 5])
    with pytest.raises(ValueError, match="dilations .* CNN keyword.*mit_b0"):
        TrainConfig(backbone="mit_b0", dilations=(1, 2, 3, 5))
