"""The phantom stream of the wrong-perception benchmark: drawn from the estimated lip whenever the source tilts,
and read by the env's own lifting as a confident stream that lands short of the mouth."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.wrong_perception import UNGUARDED, PhantomStream
from pourit_gym.liquid_distance import perceived_distance
from tests.helpers import CAMERA, TARGET
from tests.helpers import tilted_source as _source


def test_the_phantom_appears_only_when_the_source_tilts_and_reads_as_a_stream():
    phantom = PhantomStream()
    rgb = np.zeros((CAMERA.height, CAMERA.width, 3), np.uint8)
    upright = phantom.predict_with_poses(rgb, CAMERA.K, CAMERA.T_world_cam, _source(0.0), TARGET)
    assert not upright.any()
    tilted = phantom.predict_with_poses(rgb, CAMERA.K, CAMERA.T_world_cam, _source(1.0), TARGET)
    assert tilted.sum() > 20
    offset, valid, stream = perceived_distance(tilted, CAMERA, _source(1.0), TARGET)
    assert valid and len(stream) >= 5
    with pytest.raises(ValueError, match="predict_with_poses"):
        phantom.predict(rgb)
    with pytest.raises(ValueError, match="from_tilt_deg"):
        PhantomStream(from_tilt_deg=95.0)


def test_the_unguarded_servo_is_the_servo_with_its_guards_off():
    from policies.evaluate import make_policy

    cfg = make_policy(UNGUARDED, control_hz=10.0).config
    assert not cfg.hold_unconfirmed and not cfg.refute_visual_start and cfg.dry_reading_limit == float("inf")
    guarded = make_policy("servo").config
    assert guarded.hold_unconfirmed and guarded.refute_visual_start and guarded.dry_reading_limit < 5.0
