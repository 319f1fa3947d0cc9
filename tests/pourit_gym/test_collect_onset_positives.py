"""Onset positives (off by default): frames of the stream's first steps beside their empty twins, in train
only, and nothing else moves.

That training reads them only with the config key ``onset_positives``, and pairs each with its twin, is checked with
the hard negatives' by the parametrised
``test_collect_hard_negatives.py::test_training_reads_an_extra_only_when_asked_and_pairs_it``."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from perception.data.format import SPLITS, read_manifest
from perception.data.tools import check_dataset
from pourit_gym.collect import ONSET_MIN_PIXELS, CollectConfig


@pytest.fixture(scope="module")
def with_onset(small_dataset_extras) -> Path:
    """The small dataset with two onset positives per train pour (the default makes none; this one has two hard
    negatives a pour too, which the tests here leave aside)."""
    return small_dataset_extras


def _onset(root: Path, split: str) -> list[dict]:
    return [r for r in read_manifest(root / split) if r.get("onset_positive")]


def test_onset_positives_are_early_stream_frames_with_their_empty_twins_in_train_only(with_onset):
    onset = {r["file"]: r for r in _onset(with_onset, "train")}
    assert len(onset) >= 4 and all(r["kind"] == "pour" for r in onset.values())
    for split in SPLITS[1:]:
        assert _onset(with_onset, split) == []
    full = [r for r in onset.values() if r["variant"] == "full"]
    assert len(full) * 2 == len(onset)
    records = read_manifest(with_onset / "train")
    for r in full:
        twin = onset[r["pair"]]
        assert r["label"] == 1 and twin["label"] == 0 and twin["variant"] == "empty" and twin["frame"] == r["frame"]
        assert r["liquid_pixels"] >= ONSET_MIN_PIXELS and twin["liquid_pixels"] == 0
        mask = cv2.imread(str(with_onset / "train" / "masks_full_supervision" / Path(r["file"]).name), 0)
        assert (mask > 0).sum() == r["liquid_pixels"]  # label 1 is the truth: the stream is in view
        # from the stream's first steps: no ordinary positive of its pour comes much earlier
        same_pour = [x["frame"] for x in records if x["episode"] == r["episode"] and x["kind"] == "pour"
                     and x["label"] == 1 and not x.get("onset_positive")]
        assert not same_pour or r["frame"] <= min(same_pour) + 6
    assert json.loads((with_onset / "dataset.json").read_text())["counts"]["train"]["onset_positive"] == len(onset)
    assert check_dataset(with_onset).ok


def test_onset_positives_come_last_and_need_a_count(with_onset):
    # that every other record and file is byte-identical to the plain dataset's is checked, for both extras of this
    # shared dataset, by test_collect_hard_negatives.py::test_without_hard_negatives_every_other_file_is_byte_identical
    records = read_manifest(with_onset / "train")
    first = next(i for i, r in enumerate(records) if r.get("onset_positive"))
    assert all(r.get("onset_positive") for r in records[first:])  # after the hard negatives too
    with pytest.raises(ValueError, match="onset_positives_per_episode"):
        CollectConfig.small(onset_positives_per_episode=-1)


def test_check_flags_an_onset_positive_paired_with_an_ordinary_negative(with_onset, tmp_path):
    import shutil

    copy = tmp_path / "ds"
    shutil.copytree(with_onset, copy)
    recs = read_manifest(copy / "train")
    onset = next(r for r in recs if r.get("onset_positive") and r["label"] == 1)
    del next(r for r in recs if r["file"] == onset["pair"])["onset_positive"]
    (copy / "train" / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    report = check_dataset(copy)
    assert not report.ok and any("opposite-label partner" in p.message for p in report.problems)
