"""The one path from a mask to the liquid distance: the source's own contents, seen through its wall, are not read
as a stream, and a stream leaving the lip still is."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.wrong_perception import PhantomStream
from perception.geometry.body import source_body_mask
from pourit_gym.liquid_distance import SOURCE_BODY_SCALE, perceived_distance
from tests.helpers import CAMERA, TARGET
from tests.helpers import tilted_source as _source


def test_liquid_inside_the_source_body_is_no_stream():
    source = _source(1.2)
    contents = source_body_mask(CAMERA.K, CAMERA.T_world_cam, source, (CAMERA.height, CAMERA.width),
                                radial_scale=0.9)  # a glass source's contents, where the body is
    assert contents.sum() > 100
    offset, valid, stream = perceived_distance(contents, CAMERA, source, TARGET)
    assert not valid and len(stream) == 0 and np.all(np.isnan(offset))
    _, _, everything = perceived_distance(contents, CAMERA, source, TARGET, body_scale=0)
    assert len(everything) >= 5  # without the body test the same pixels are lifted as a stream
    assert SOURCE_BODY_SCALE > 1.0  # the stub sees a source too small: the test widens it


def test_a_stream_from_the_lip_reads_the_same_with_the_body_test():
    source = _source(1.2)
    stream_mask = PhantomStream().predict_with_poses(np.zeros((CAMERA.height, CAMERA.width, 3), np.uint8),
                                                     CAMERA.K, CAMERA.T_world_cam, source, TARGET)
    with_test, valid, _ = perceived_distance(stream_mask, CAMERA, source, TARGET)
    without, valid_without, _ = perceived_distance(stream_mask, CAMERA, source, TARGET, body_scale=0)
    assert valid and valid_without
    assert np.linalg.norm(np.asarray(with_test) - np.asarray(without)) < 0.005


@pytest.mark.parametrize("bad", [-0.5, float("nan"), float("inf")])
def test_a_bad_body_scale_is_named(bad):
    with pytest.raises(ValueError, match="body_scale"):
        perceived_distance(np.zeros((CAMERA.height, CAMERA.width), bool), CAMERA, _source(1.2), TARGET, body_scale=bad)
