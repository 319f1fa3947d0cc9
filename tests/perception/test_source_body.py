"""The estimated source body (perception/geometry/body.py) and the stage-2 pseudo labels it sets to background."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from perception.data.datasets import DatasetError, LiquidClassificationDataset, record_source_body
from perception.geometry.body import source_body_mask
from perception.geometry.roi import RoiSpec

K = np.array([[300.0, 0.0, 128.0], [0.0, 300.0, 128.0], [0.0, 0.0, 1.0]])
CAMERA_AT_ORIGIN = np.eye(4)  # looking down +z
UPRIGHT = {"position": [0.0, 0.0, 1.0], "rotation": np.eye(3).tolist(), "size": [0.2, 0.1]}  # axis along image y


def test_the_body_is_the_projected_cylinder():
    mask = source_body_mask(K, CAMERA_AT_ORIGIN, UPRIGHT, (256, 256), radial_scale=1.0)
    assert mask[128, 128]  # the centre
    # 0.2 m tall at 1 m: +-30 px along y; the 0.05 m radius (its near side at 0.95 m: ~15.8 px) along x
    assert mask[128 + 27, 128] and mask[128 - 27, 128] and not mask[128 + 36, 128] and not mask[128 - 36, 128]
    assert mask[128, 128 + 13] and not mask[128, 128 + 20]
    wider = source_body_mask(K, CAMERA_AT_ORIGIN, UPRIGHT, (256, 256), radial_scale=1.3)
    assert (wider >= mask).all() and wider.sum() > mask.sum()


def test_a_body_behind_the_camera_is_empty_and_bad_input_is_named():
    behind = {**UPRIGHT, "position": [0.0, 0.0, -1.0]}
    assert not source_body_mask(K, CAMERA_AT_ORIGIN, behind, (256, 256)).any()
    with pytest.raises(ValueError, match="radial_scale"):
        source_body_mask(K, CAMERA_AT_ORIGIN, UPRIGHT, (256, 256), radial_scale=0.0)
    with pytest.raises(ValueError, match="positive size"):
        source_body_mask(K, CAMERA_AT_ORIGIN, {**UPRIGHT, "size": [0.2, float("nan")]}, (256, 256))


def test_the_dataset_draws_the_body_with_the_crop_and_its_flip(small_dataset):
    plain = LiquidClassificationDataset(small_dataset, "train", augment=False, roi=RoiSpec(), roi_size=48,
                                        source_body=1.1)
    pos = next(i for i, r in enumerate(plain.records) if r["label"] == 1)
    body = plain[pos]["source_body"]
    assert body.shape == (48, 48) and body.dtype == torch.bool and 0 < int(body.sum()) < 48 * 48
    assert "source_body" not in LiquidClassificationDataset(small_dataset, "train", augment=False, roi=RoiSpec(),
                                                            roi_size=48)[pos]
    for seed in range(6):  # the augmented crop: the mask is the record's body in the drawn box, mirrored with it
        aug = LiquidClassificationDataset(small_dataset, "train", roi=RoiSpec(), roi_size=48, source_body=1.1,
                                          generator=torch.Generator().manual_seed(seed))
        item = aug[pos]
        expect = record_source_body(aug.records[pos], _box(item["box"]), 48, 1.1)
        flipped = bool(item["flip"])
        assert torch.equal(item["source_body"], expect.flip(-1) if flipped else expect)


def _box(t: torch.Tensor):
    from perception.geometry.roi import Box

    return Box(*[int(v) for v in t])


def test_a_record_without_a_source_estimate_is_named(small_dataset):
    ds = LiquidClassificationDataset(small_dataset, "train", augment=False, roi=RoiSpec(), roi_size=48,
                                     source_body=1.1)
    record = {**ds.records[0], "pose_estimates": {}}
    with pytest.raises(DatasetError, match="source body"):
        record_source_body(record, _box(torch.tensor([0, 0, 48])), 48, 1.1)
    with pytest.raises(ValueError, match="needs roi"):
        LiquidClassificationDataset(small_dataset, "train", source_body=1.1)
