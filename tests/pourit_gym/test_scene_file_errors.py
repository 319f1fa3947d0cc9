"""Bad scene files: one ValueError naming the file, the field and the bad value; what a scene asks for, it gets."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from pourit_gym.env import PourEnv
from pourit_gym.episode import EpisodeSampler
from pourit_gym.scene_config import SEEN, ContainerSpec, LiquidSpec, load_scene_file


@pytest.mark.parametrize(
    "raw, message",
    [
        ({"distractors": 5}, r"distractors must be a \[low, high\] pair of integers, got 5"),
        ({"liquid_ml": 150}, r"liquid_ml must be a \[low, high\] pair of numbers, got 150"),
        ({"liquid_ml": [200]}, r"liquid_ml needs a \[low, high\] pair .*\[200\]"),
        ({"distractors": [0.5, 2]}, r"distractors must be a \[low, high\] pair of integers"),
        ({"distractors": [0, 9]}, r"distractors must satisfy 0 <= low <= high <= 8, got \[0, 9\]"),
        ({"camera": {"width": "wide"}}, "scene camera: width must be an integer, got 'wide'"),
        ({"camera": {"eye": [1, 2]}}, r"scene camera: eye must be a list of 3 numbers, got \[1, 2\]"),
        ({"lighting": {"ambient": 0.5}}, r"scene lighting: ambient must be a \[low, high\] pair of numbers, got 0.5"),
        ({"lighting": {"direction_jitter": "x"}}, "scene lighting: direction_jitter must be a number, got 'x'"),
        ({"liquids": [{"name": 5, "color": [1, 1, 1], "opacity": 0.5}]}, r"liquids\[0\]: name must be a string, got 5"),
        ({"backgrounds": [{"name": "b", "wall_texture": 5}]}, "wall_texture must be a string or null, got 5"),
        ({"targets": [{"name": "t", "profile": 5}]}, "profile must be a list of \\[height, radius\\] pairs"),
        ({"extends": ["seen"]}, "extends"),
        ({"name": 3}, "name must be a string, got 3"),
    ],
)
def test_a_wrong_type_names_the_file_the_field_and_the_value(tmp_path, raw, message):
    path = tmp_path / "bad_scene.json"
    path.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=message) as info:
        load_scene_file(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_names_must_be_strings_in_python_too():
    with pytest.raises(ValueError, match="liquid: name must be a non-empty string, got 7"):
        LiquidSpec(7, (0.5, 0.5, 0.5), 0.5)
    with pytest.raises(ValueError, match="container: name must be a non-empty string"):
        ContainerSpec("", ((0.0, 0.03), (0.1, 0.03)))


def test_a_scene_asking_for_8_distractors_gets_8():
    scene = dataclasses.replace(SEEN, distractors=(8, 8))
    ep = EpisodeSampler(scene, "static").sample(np.random.default_rng(0))
    assert sum(d is not None for d in ep.distractors) == 8
    env = PourEnv(scene=scene, perception="none")
    try:
        env.reset(seed=0)
        assert len(env.world.distractors) == 8
        assert all(env.sim.get_pose(b)[0][2] > 0 for b in env.world.distractors)  # on the table, none parked
    finally:
        env.close()
