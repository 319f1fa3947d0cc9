"""The reading calibration: the classifier's score and temporal consistency folded into the confidence."""

from __future__ import annotations

import numpy as np
import pytest

from perception.geometry.confidence import ReadingCalibration


def test_the_score_factor_rises_from_the_floor_to_one():
    cal = ReadingCalibration(score_floor=0.99)
    assert cal.score_factor(0.98) == 0.0 and cal.score_factor(1.0) == pytest.approx(1.0)
    assert cal.score_factor(0.9975) == pytest.approx(np.sqrt(0.75))
    assert cal.score_factor(None) == 1.0  # a user's mask without a score is not discounted
    assert cal.score_factor(float("nan")) == 0.0
    assert ReadingCalibration(score_floor=0.0).score_factor(0.2) == 1.0  # floor 0: no score factor
    assert cal.score_factor(0.2, floor=0.0) == 1.0 and cal.score_factor(0.75, floor=0.5) == pytest.approx(np.sqrt(0.5))
    with pytest.raises(ValueError, match="floor"):
        cal.score_factor(0.5, floor=1.0)


def test_a_reading_without_a_consistent_predecessor_is_discounted():
    cal = ReadingCalibration(first_reading=0.6, jump=0.03)
    assert cal.temporal_factor(np.array([0.0, 0.01]), None) == 0.6
    assert cal.temporal_factor(np.array([0.0, 0.01]), np.array([0.0, 0.02])) == 1.0
    assert cal.temporal_factor(np.array([0.0, 0.01]), np.array([0.0, 0.05])) == 0.6


@pytest.mark.parametrize("bad", [dict(score_floor=1.0), dict(score_floor=-0.1), dict(first_reading=1.5),
                                 dict(jump=0.0)])
def test_bad_calibration_values_are_named(bad):
    (key, value), = bad.items()
    with pytest.raises(ValueError, match=key):
        ReadingCalibration(**bad)


def test_the_adapter_folds_the_calibration_into_its_confidence(monkeypatch):
    """The same mask read twice: the first reading has no predecessor, the second is consistent with it."""
    from pourit_gym import perception_adapter as pa

    class Fixed(pa._MaskPerception):
        calibration = ReadingCalibration(first_reading=0.5)

        def mask(self, frame, camera, source, target):
            return np.zeros((2, 2), bool), None

    monkeypatch.setattr(pa, "perceived_distance", lambda *a: (np.array([0.0, 0.01]), True, np.zeros((0, 3))))
    monkeypatch.setattr(pa, "reading_confidence", lambda *a: 0.8)
    monkeypatch.setattr(pa, "estimated_mouth_center", lambda est: np.zeros(3))
    adapter = Fixed()
    adapter.reset()
    ctx = pa.PerceptionContext(lambda: None, None, None, None, lambda: np.zeros((0, 3)), lambda: np.zeros(3))
    assert adapter.perceive(ctx).confidence == pytest.approx(0.4)
    assert adapter.perceive(ctx).confidence == pytest.approx(0.8)
    adapter.reset()
    assert adapter.perceive(ctx).confidence == pytest.approx(0.4)


def test_a_segmenter_read_ungated_has_no_score_factor(monkeypatch):
    """ModelPerception takes the segmenter's own ``gate`` as the score factor's floor: gate 0 (read ungated), none;
    a segmenter without one, the calibration's floor (0.5)."""
    from pourit_gym import perception_adapter as pa
    from perception.result import SegmentationResult

    class Seg:
        def __init__(self, gate=None):
            if gate is not None:
                self.gate = gate

        def predict(self, rgb):
            return SegmentationResult(np.zeros((2, 2), np.float32), np.zeros((2, 2), bool), 0.3)

    class Frame:
        rgb = np.zeros((2, 2, 3), np.uint8)
        liquid_mask = np.zeros((2, 2), bool)

    monkeypatch.setattr(pa, "perceived_distance", lambda *a: (np.array([0.0, 0.01]), True, np.zeros((0, 3))))
    monkeypatch.setattr(pa, "reading_confidence", lambda *a: 0.8)
    monkeypatch.setattr(pa, "estimated_mouth_center", lambda est: np.zeros(3))
    ctx = pa.PerceptionContext(lambda: Frame(), None, None, None, lambda: np.zeros((0, 3)), lambda: np.zeros(3))
    for seg, expected in ((Seg(0.0), 0.8), (Seg(0.2), 0.8 * np.sqrt(0.125)), (Seg(), 0.0)):
        adapter = pa.ModelPerception(seg)
        adapter.reset()
        assert adapter.perceive(ctx).confidence == pytest.approx(expected)
