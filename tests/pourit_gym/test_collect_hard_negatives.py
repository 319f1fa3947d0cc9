"""Hard negatives (off by default): dry frames of the full run beside their empty twins, in train only, and
nothing else moves."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from perception.data.datasets import LiquidClassificationDataset, LiquidSegmentationDataset
from perception.data.format import SPLITS, read_manifest
from perception.data.tools import check_dataset
from perception.training.config import TrainConfig
from perception.training.loop import PairedBatchSampler
from pourit_gym.collect import CollectConfig


@pytest.fixture(scope="module")
def with_hard(small_dataset_extras) -> Path:
    """The small dataset with two hard negatives per train pour (the small preset makes none; this one has two
    onset positives a pour too, which the tests here leave aside)."""
    return small_dataset_extras


def _hard(root: Path, split: str) -> list[dict]:
    return [r for r in read_manifest(root / split) if r.get("hard_negative")]


def test_hard_negatives_are_dry_full_frames_with_their_empty_twins_in_train_only(with_hard):
    hard = {r["file"]: r for r in _hard(with_hard, "train")}
    assert len(hard) >= 4 and all(r["label"] == 0 and r["kind"] == "pour" for r in hard.values())
    for split in SPLITS[1:]:
        assert _hard(with_hard, split) == []  # the test and validation splits keep the paper's format
    full = [r for r in hard.values() if r["variant"] == "full"]
    assert len(full) * 2 == len(hard)
    differ = []
    for r in full:
        twin = hard[r["pair"]]
        assert twin["variant"] == "empty" and twin["pair"] == r["file"] and twin["frame"] == r["frame"]
        assert r["volume_ml"] > 0 and twin["volume_ml"] == 0 and r["liquid_pixels"] == twin["liquid_pixels"] == 0
        mask = cv2.imread(str(with_hard / "train" / "masks_full_supervision" / Path(r["file"]).name), 0)
        assert not mask.any()  # no liquid in the air: label 0 is the truth
        a, b = (cv2.imread(str(with_hard / "train" / x["file"])).astype(int) for x in (r, twin))
        differ.append(bool((np.abs(a - b).max(-1) > 0).any()))
    assert sum(differ) >= len(full) // 2  # the contents show (the cue they take away; not in an opaque bottle)
    assert json.loads((with_hard / "dataset.json").read_text())["counts"]["train"]["hard_negative"] == len(hard)
    assert check_dataset(with_hard).ok


def test_without_hard_negatives_every_other_file_is_byte_identical(with_hard, small_dataset):
    """Without the extras (hard negatives and onset positives: this dataset has both), the plain dataset."""
    plain = small_dataset  # the default: none
    assert _hard(plain, "train") == []
    for split in SPLITS:
        kept = [r for r in read_manifest(with_hard / split)
                if not r.get("hard_negative") and not r.get("onset_positive")]
        assert kept == read_manifest(plain / split)  # the same records, in the same order
        for r in kept:
            assert (plain / split / r["file"]).read_bytes() == (with_hard / split / r["file"]).read_bytes()
    with pytest.raises(ValueError, match="hard_negatives_per_episode"):
        CollectConfig.small(hard_negatives_per_episode=-1)


@pytest.mark.parametrize(("key", "marker", "labels"), [("hard_negatives", "hard_negative", {0.0}),
                                                     ("onset_positives", "onset_positive", {0.0, 1.0})])
def test_training_reads_an_extra_only_when_asked_and_pairs_it(with_hard, key, marker, labels):
    """Hard negatives (0/0 pairs) and onset positives (1/0 pairs) alike: read only with their config key."""
    plain = LiquidClassificationDataset(with_hard, "train", augment=False)
    both = LiquidClassificationDataset(with_hard, "train", augment=False, **{key: True})
    n_extra = sum(1 for r in read_manifest(with_hard / "train") if r.get(marker))
    assert n_extra >= 4 and len(both) == len(plain) + n_extra and not any(r.get(marker) for r in plain.records)
    if key == "hard_negatives":
        seg = LiquidSegmentationDataset(with_hard, "train", full_supervision=True, hard_negatives=True)
        assert len(seg) == len(both)
    sampler = PairedBatchSampler(both.records, 4, torch.Generator().manual_seed(0))
    extra_pairs = [(i, j) for i, j in sampler.pairs if both.records[i].get(marker)]
    assert len(extra_pairs) * 2 == n_extra  # each pair once
    for i, j in extra_pairs:
        assert both.records[i]["pair"] == both.records[j]["file"] and {both.labels[i], both.labels[j]} == labels
    assert len(sampler.pairs) == len(PairedBatchSampler(plain.records, 4, torch.Generator()).pairs) + len(extra_pairs)
    with pytest.raises(ValueError, match=key):
        TrainConfig(**{key: "yes"})


def test_check_flags_a_hard_negative_whose_twin_is_a_positive(with_hard, tmp_path):
    import shutil

    copy = tmp_path / "ds"
    shutil.copytree(with_hard, copy)
    path = copy / "train" / "manifest.jsonl"
    recs = read_manifest(copy / "train")
    hard = next(r for r in recs if r.get("hard_negative"))
    positive = next(r for r in recs if r["label"] == 1)
    hard["pair"] = positive["file"]
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))
    report = check_dataset(copy)
    assert not report.ok and any("hard-negative twin" in p.message for p in report.problems)
