"""Stage 2 (self-training on a frozen CAM teacher): training, loading, the pseudo labels' sources, bad teachers."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

import perception.registry as registry
from perception.factory import make_perception
from perception.geometry.roi import Box
from perception.methods.loader import make_method
from perception.methods.self_training import SelfTraining
from perception.segmenter import LearnedSegmenter
from perception.training.loop import TrainConfig, train

BASE = dict(image_size=48, batch_size=4, iterations=2, warmup_iterations=1, lr_warmup_iterations=1, eval_every=2,
            eval_images=4, threads=1, roi=True, third_stride=1)
CNN, MIT = dict(backbone="cnn_s4"), dict(backbone="mit_b0")


def _log(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def teachers(small_dataset, tmp_path_factory) -> dict[str, Path]:
    """Tiny stage-1 runs: plain CAM on the CNN, PourIt! on MiT-B0, and a supervised (dense, no CAM) model."""
    root = tmp_path_factory.mktemp("teachers")
    runs = {"cam_cnn": dict(method="cam", **CNN), "pourit_mit": dict(method="pourit", **MIT),
            "supervised_cnn": dict(method="supervised", **CNN)}
    return {k: train(TrainConfig(**BASE, **kw), small_dataset, root / k, progress=False) for k, kw in runs.items()}


def _student(teacher: Path, **kw) -> TrainConfig:
    return TrainConfig(**{**BASE, "iterations": 3, "eval_every": 3, "teacher_checkpoint": str(teacher), **kw})


@pytest.mark.parametrize("method, teacher, arch, extra", [
    ("cam_st", "cam_cnn", CNN, {}),
    ("cam_st", "cam_cnn", CNN, dict(decoder_stride=2, student_init="scratch")),
    ("pourit_st", "pourit_mit", MIT, {}),
])
def test_stage_2_trains_on_either_backbone_and_loads_without_its_teacher(small_dataset, teachers, tmp_path, method,
                                                                          teacher, arch, extra):
    cfg = _student(teachers[teacher], method=method, **arch, **extra)
    ckpt = train(cfg, small_dataset, tmp_path / "st", progress=False)
    log = _log(ckpt.parent)
    assert [r["step"] for r in log] == [0, 1, 2] and "val_mIoU" in log[-1]
    assert all(r["l_seg"] > 0 and 0 < r["pseudo_liquid"] < 1 and r["loss"] > r["l_cls"] for r in log)
    copy = tmp_path / "shipped"  # the student alone, as it would ship: no teacher on this machine
    copy.mkdir()
    shutil.copyfile(ckpt, copy / "student.pt")
    (copy / "student.json").write_text((ckpt.parent / "config.json").read_text())
    seg = LearnedSegmenter(copy / "student.pt")
    assert isinstance(seg.method, SelfTraining) and seg.method.teacher is None
    res = seg.predict(np.full((256, 256, 3), 90, np.uint8), box=Box(40, 40, 120))
    assert res.cam.shape == (256, 256) and 0.0 <= res.score <= 1.0


def test_the_student_starts_as_its_teacher(teachers):
    method = make_method(_student(teachers["cam_cnn"], method="cam_st", **CNN))
    model = method.build_model()
    method.prepare(model)
    teacher = method.teacher.model.state_dict()
    own = model.state_dict()
    assert all(torch.equal(own[k], v) for k, v in teacher.items())
    assert any(k.startswith("decoder.") for k in own) and not any(k.startswith("decoder.") for k in teacher)
    assert not method.teacher.model.training and not any(p.requires_grad for p in method.teacher.model.parameters())


def test_a_narrow_field_teacher_teaches_a_wide_field_student_from_scratch_only(small_dataset, tmp_path):
    narrow = train(TrainConfig(method="cam", dilations=(1, 1, 2, 2), **{**BASE, **CNN}), small_dataset,
                   tmp_path / "narrow", progress=False)
    with pytest.raises(ValueError, match=r"dilations \(1, 1, 2, 2\) there vs None here"):
        # starting from the teacher's weights needs the teacher's field
        train(_student(narrow, method="cam_st", **CNN), small_dataset, tmp_path / "bad", progress=False)
    with pytest.raises(ValueError, match="image_size 48 there vs 64 here"):  # from scratch too, the same input
        train(_student(narrow, method="cam_st", student_init="scratch", image_size=64, **CNN), small_dataset,
              tmp_path / "bad", progress=False, overwrite=True)
    cfg = _student(narrow, method="cam_st", student_init="scratch", **CNN)
    method = make_method(cfg)
    student = method.build_model()
    method.prepare(student)
    field = lambda model: tuple(stage[0].conv1[0].dilation[0] for stage in model.encoder.stages)  # noqa: E731
    assert field(method.teacher.model) == (1, 1, 2, 2) and field(student) == (1, 2, 4, 8)
    train(cfg, small_dataset, tmp_path / "wide", progress=False)


def test_a_further_round_takes_the_previous_student_as_its_teacher(small_dataset, teachers, tmp_path):
    first = train(_student(teachers["cam_cnn"], method="cam_st", **CNN), small_dataset, tmp_path / "r1",
                  progress=False)
    method = make_method(_student(first, method="cam_st", **CNN))
    model = method.build_model()
    method.prepare(model)
    assert isinstance(method.teacher.method, SelfTraining)
    assert all(torch.equal(model.state_dict()[k], v) for k, v in method.teacher.model.state_dict().items())
    images, labels = torch.randn(2, 3, 48, 48), torch.tensor([1.0, 0.0])
    prob = method.teacher.cam(images, labels)  # the student's probability, label-gated: not min-max stretched
    ungated = method.teacher.model.liquid_probability(images)[0]
    assert torch.allclose(prob[0], ungated[0]) and (prob[1] == 0).all()
    assert set(method.targets(images, labels).unique().tolist()) <= {0, 1, 255}
    second = train(_student(first, method="cam_st", **CNN), small_dataset, tmp_path / "r2", progress=False)
    assert _log(second.parent)[-1]["l_seg"] > 0
    with pytest.raises(ValueError, match=r"is a 'cam_st' model.*PourIt teacher \(or a 'pourit_st' model of a prev"):
        train(_student(first, method="pourit_st", **CNN), small_dataset, tmp_path / "bad", progress=False)


def test_pseudo_labels_come_from_each_image_alone(small_dataset, teachers):
    """A positive's labels do not change with what else is in the batch (its twin included): no pixel comparison."""
    from perception.data.datasets import LiquidClassificationDataset
    from perception.geometry.roi import RoiSpec

    method = make_method(_student(teachers["cam_cnn"], method="cam_st", pseudo_low=0.3, pseudo_high=0.6, **CNN))
    method.prepare(method.build_model())
    ds = LiquidClassificationDataset(small_dataset, "train", augment=False, roi=RoiSpec(), roi_size=48)
    pos = next(i for i, r in enumerate(ds.records) if r["label"] == 1)
    twin = next(i for i, r in enumerate(ds.records) if r["file"] == ds.records[pos]["pair"])
    images = torch.stack([ds[pos]["image"], ds[twin]["image"]])
    labels = torch.tensor([1.0, 0.0])
    together = method.targets(images, labels)
    alone = method.targets(images[:1], labels[:1])
    assert torch.equal(together[:1], alone)
    assert (together[1] == 0).all()  # a negative is all background
    assert set(together[0].unique().tolist()) <= {0, 1, 255}


def test_the_refinement_the_student_learns_from_follows_its_config(small_dataset, teachers):
    """par_colour_scale and par_resolution reach the pseudo labels: they are the hand-made PAR of the teacher's CAM."""
    from perception.cam.refinement import PixelAdaptiveRefinement, pseudo_labels, refine_cam
    from perception.data.datasets import LiquidClassificationDataset
    from perception.geometry.roi import RoiSpec

    ds = LiquidClassificationDataset(small_dataset, "train", augment=False, roi=RoiSpec(), roi_size=48)
    pos = [i for i, r in enumerate(ds.records) if r["label"] == 1][:2]
    images, labels = torch.stack([ds[i]["image"] for i in pos]), torch.ones(len(pos))
    targets = {}
    for scale, resolution in ((0.3, 0.5), (0.15, 1.0)):
        method = make_method(_student(teachers["cam_cnn"], method="cam_st", pseudo_low=0.15, pseudo_high=0.45,
                                      par_colour_scale=scale, par_resolution=resolution, **CNN))
        method.prepare(method.build_model())
        cam = method.teacher.cam(images, labels)
        by_hand = refine_cam(PixelAdaptiveRefinement(w_rgb=scale), images, cam, labels > 0.5, resolution)
        targets[scale] = method.targets(images, labels)
        assert torch.equal(targets[scale], pseudo_labels(by_hand, labels, 0.15, 0.45))
    assert not torch.equal(targets[0.3], targets[0.15])


def test_bad_teachers_are_named(small_dataset, teachers, tmp_path):
    cnn_cam = teachers["cam_cnn"]
    with pytest.raises(ValueError, match="stage 2.*teacher_checkpoint"):
        make_method(TrainConfig(method="cam_st", **{**BASE, **CNN}))
    with pytest.raises(ValueError, match="teacher_checkpoint.*'pourit'.*no teacher"):
        make_method(TrainConfig(method="pourit", teacher_checkpoint=str(cnn_cam), **{**BASE, **CNN}))
    cases = [
        (dict(method="cam_st", teacher_checkpoint=str(tmp_path / "none.pt"), **CNN), r"none\.pt.*not found"),
        (dict(method="pourit_st", **CNN), "is a 'cam' model.*PourIt teacher"),
        (dict(method="cam_st", teacher_checkpoint=str(teachers["supervised_cnn"]), **CNN),
         "is a 'supervised' model.*PlainCam teacher"),
        (dict(method="cam_st", teacher_checkpoint=str(teachers["pourit_mit"]), **CNN), "is a 'pourit' model"),
        (dict(method="pourit_st", teacher_checkpoint=str(teachers["pourit_mit"]), **CNN),
         "backbone 'mit_b0' there vs 'cnn_s4' here"),
        (dict(method="cam_st", image_size=64, **CNN), "image_size 48 there vs 64 here"),
    ]
    for kw, match in cases:
        cfg = _student(cnn_cam, **kw)
        with pytest.raises(ValueError, match=match):
            train(cfg, small_dataset, tmp_path / "bad", progress=False, overwrite=True)
    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copyfile(cnn_cam, lone / "teacher.pt")  # a model without its config
    with pytest.raises(ValueError, match="teacher_checkpoint.*config.*not found"):
        train(_student(lone / "teacher.pt", method="cam_st", **CNN), small_dataset, tmp_path / "bad",
              progress=False, overwrite=True)
    for key, value in (("pseudo_low", 0.8), ("student_init", "imagenet"), ("decoder_stride", 8),
                       ("par_colour_scale", 0.0), ("par_colour_scale", float("nan")), ("par_resolution", 0.25)):
        with pytest.raises(ValueError, match=f"{key}.*{value!r}"):
            dataclasses.replace(_student(cnn_cam, method="cam_st", **CNN), **{key: value})


def test_a_missing_shipped_stage_2_checkpoint_is_a_clear_error(monkeypatch, tmp_path):
    assert registry.MODELS["pourit"].method == "pourit_st"
    monkeypatch.setattr(registry, "CHECKPOINTS", tmp_path)
    with pytest.raises(ValueError, match=r"pourit\.pt.*pourit reproduce pourit"):
        make_perception("pourit")


def test_targets_made_on_the_drawing_thread_give_the_same_losses(teachers):
    """The loop adds batch_targets() to a batch on its batch-drawing thread; losses() must then be what it computes
    from the bare batch (torch's global stream reset before each, as the student's dropout draws from it)."""
    method = make_method(_student(teachers["cam_cnn"], method="cam_st", **CNN))
    model = method.build_model()
    method.prepare(model)
    batch = {"image": torch.randn(4, 3, 48, 48), "label": torch.tensor([1.0, 0.0, 1.0, 0.0])}
    torch.manual_seed(0)
    bare = method.losses(model, batch, 0)
    torch.manual_seed(0)
    prepared = method.losses(model, {**batch, **method.batch_targets(batch)}, 0)
    assert torch.equal(bare[0], prepared[0]) and torch.equal(bare[1], prepared[1])
    assert all(torch.equal(bare[2][k], prepared[2][k]) for k in bare[2])


class _OneThreadEpoch:
    """What the loop did before it drew batches on a second thread: draw, prepare and train, one after another."""

    def __init__(self, batches, prepare, loader_generators) -> None:
        self._batches, self._prepare, self._gens = iter(batches), prepare, loader_generators

    def __iter__(self):
        return self

    def __next__(self):
        from perception.training.prefetch import Prefetched

        batch = next(self._batches)
        return Prefetched(self._prepare(batch), {k: g.get_state() for k, g in self._gens.items()})

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass


def test_stage_2_on_the_batch_drawing_thread_is_the_one_thread_run_bit_for_bit(small_dataset, teachers, tmp_path,
                                                                                 monkeypatch):
    from tests.helpers import rerun_log

    cfg = _student(teachers["cam_cnn"], method="cam_st", **CNN, iterations=8, eval_every=4)  # crosses epochs
    threaded = train(cfg, small_dataset, tmp_path / "threaded", progress=False)
    monkeypatch.setattr("perception.training.loop.PrefetchedEpoch", _OneThreadEpoch)
    serial = train(cfg, small_dataset, tmp_path / "serial", progress=False)
    assert rerun_log(threaded.parent) == rerun_log(serial.parent)
    assert threaded.read_bytes() == serial.read_bytes()


def test_body_background_labels_the_source_body_background_and_nothing_else(small_dataset, teachers, tmp_path):
    """With body_background the pseudo labels inside the estimated source body are background, the rest unchanged;
    a run trains with it end to end, and a batch without the masks is a clear error."""
    from perception.data.datasets import LiquidClassificationDataset
    from perception.geometry.roi import RoiSpec

    cfg = _student(teachers["cam_cnn"], method="cam_st", pseudo_low=0.0, pseudo_high=0.0, body_background=1.1, **CNN)
    method = make_method(cfg)
    method.prepare(method.build_model())
    ds = LiquidClassificationDataset(small_dataset, "train", augment=False, roi=RoiSpec(), roi_size=48,
                                     source_body=1.1)
    pos = [i for i, r in enumerate(ds.records) if r["label"] == 1][:2]
    batch = {k: torch.stack([ds[i][k] for i in pos]) for k in ("image", "label", "source_body")}
    body = batch["source_body"]
    assert body.any()
    plain = method.targets(batch["image"], batch["label"])
    assert (plain == 1).all()  # high 0: every pixel of a positive is liquid without the body
    target = method.batch_targets(batch)["pseudo_target"]
    assert (target[body] == 0).all() and torch.equal(target[~body], plain[~body])
    with pytest.raises(ValueError, match="source_body"):
        method.batch_targets({k: batch[k] for k in ("image", "label")})
    ckpt = train(cfg, small_dataset, tmp_path / "body", progress=False)
    assert [r["step"] for r in _log(ckpt.parent)] == [0, 1, 2]


def test_bad_body_background_is_named():
    with pytest.raises(ValueError, match="body_background"):
        TrainConfig(method="cam_st", body_background=-1.0, roi=True)
    with pytest.raises(ValueError, match="set roi true"):
        TrainConfig(method="cam_st", body_background=1.1, roi=False)
