"""The camera's rate: a frame every ``control_hz / perception_hz`` control steps, its reading repeated between."""

from __future__ import annotations

import numpy as np
import pytest

from pourit_gym.control import perception_period
from pourit_gym.env import PourEnv


class CountingSegmenter:
    """A segmenter that counts the frames it is given and never sees liquid."""

    def __init__(self) -> None:
        self.frames = 0

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        self.frames += 1
        return np.zeros(rgb.shape[:2], bool)


def test_the_period_is_a_whole_number_of_control_steps():
    assert perception_period(10.0, 5.0) == 2 and perception_period(10.0, 10.0) == 1
    assert perception_period(30.0, 10.0) == 3
    for bad in (3.0, 20.0, 0.0, -5.0, float("nan"), True):
        with pytest.raises(ValueError, match="perception_hz"):
            perception_period(10.0, bad)
    with pytest.raises(ValueError, match="perception_hz"):
        PourEnv(perception="none", perception_hz=4.0)


@pytest.mark.parametrize("perception_hz, period", [(5.0, 2), (None, 1)])  # None: the control rate
def test_frames_come_at_the_camera_rate_and_their_readings_age_between(perception_hz, period):
    seg = CountingSegmenter()
    env = PourEnv(perception=seg, perception_hz=perception_hz)
    obs, _ = env.reset(seed=0)
    ages = [float(obs["distance_age"][0])]
    for _ in range(6):
        obs, *_ = env.step(np.zeros(4, np.float32))
        ages.append(float(obs["distance_age"][0]))
    env.close()
    expected = [0.1 * (k % period) for k in range(7)]
    assert ages == pytest.approx(expected, abs=1e-6)
    assert seg.frames == 1 + 6 // period  # the reset's frame, then one every period steps


def test_between_frames_the_last_reading_is_repeated():
    env = PourEnv(perception="true-distance", perception_hz=5.0)
    last, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    valid = 0
    for _ in range(120):  # pour: the source tilts until a stream runs
        obs, _, terminated, truncated, _ = env.step(np.array([0.0, 0.0, 0.0, 0.6 + 0.1 * rng.random()], np.float32))
        if obs["distance_age"][0] > 0:
            for key in ("liquid_distance", "distance_confidence"):
                np.testing.assert_array_equal(obs[key], last[key])
        last = obs
        valid += int(obs["liquid_distance"][2] > 0.5)
        if terminated or truncated:
            break
    env.close()
    assert valid >= 4  # a stream ran, and its readings were repeated
