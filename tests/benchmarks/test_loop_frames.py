"""The loop-frame benchmark: its metrics on hand-made frames, and a recorded pour scored end to end."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks import loop_frames
from benchmarks.loop_frames import FrameView, LoopFrame, Reading, score
from benchmarks.report import loop_frames_table, loop_reliability_table


def _frame(wet: bool, true_offset=(0.0, 0.0), glass=False) -> LoopFrame:
    mask = np.zeros((4, 4), bool)
    mask[0, 0] = wet
    return LoopFrame(0, FrameView(np.zeros((4, 4, 3), np.uint8), mask), None, None, None,
                     np.zeros((3 if wet else 0, 3)), np.asarray(true_offset if wet else (np.nan, np.nan), float),
                     glass, "water")


def _reading(valid: bool, confidence: float, offset=(0.0, 0.0), fires=False) -> Reading:
    s = np.zeros((4, 4), np.float32)
    s[0, 0] = float(fires)
    return Reading(valid, confidence, np.asarray(offset, float), s)


def test_metrics_on_hand_made_frames():
    frames = [_frame(False), _frame(False), _frame(True), _frame(True, (0.01, 0.0))]
    readings = [_reading(True, 0.9),  # a confident stream where nothing flies: a false stream
                _reading(True, 0.3),  # not confident: ignored
                _reading(True, 0.75, (0.03, 0.0), fires=True),  # 3 cm from the true crossing: far
                _reading(False, 0.0)]  # missed
    m = score(frames, readings, confident=0.5)
    assert (m["dry_frames"], m["wet_frames"]) == (2, 2)
    assert m["false_stream_rate"] == 0.5 and m["coverage"] == 0.5
    assert m["false_stream_rate_before_onset"] == 0.5 and m["false_stream_rate_after_pour"] is None  # all dry first
    assert m["confident_readings"] == 1 and m["far_rate"] == 1.0 and m["median_error_m"] == pytest.approx(0.03)
    by_bin = {tuple(r["bin"]): r["readings"] for r in m["reliability"]}
    assert by_bin[(0.7, 0.8)] == 1 and sum(by_bin.values()) == 1  # the false stream has no true crossing to miss
    assert 0 < m["mIoU"] < 100


class EverWet:
    """A segmenter that always reports the same real stream: a mask that fires before anything flows."""

    def __init__(self, mask: np.ndarray) -> None:
        self.mask = mask

    def predict(self, rgb):
        return self.mask


def test_a_recorded_pour_scores_the_oracle_clean_and_a_stuck_mask_as_false_streams():
    frames = loop_frames.record("validation", pours=1, seed=500)
    wet = [f for f in frames if len(f.flying)]
    assert wet and len(wet) < len(frames)  # the pour has frames before the onset and after it
    assert all(f.true_offset.shape == (2,) for f in frames)
    stuck = EverWet(max(wet, key=lambda f: f.frame.liquid_mask.sum()).frame.liquid_mask)
    rows = loop_frames.evaluate_scene(frames, ["oracle", stuck], confident=0.5)
    oracle, ever = rows["oracle"]["all"], rows["EverWet"]["all"]
    assert oracle["false_stream_rate"] == 0.0 and oracle["mIoU"] == pytest.approx(100.0)
    assert ever["false_stream_rate"] > 0.5 and ever["mIoU"] < oracle["mIoU"]
    data = {"pours": 1, "seed": 500, "confident": 0.5, "machine": "m", "command": "c",
            "scenes": {"validation": rows}}
    assert "validation" in loop_frames_table(data) and "`oracle`" in loop_reliability_table(data)
