"""The Gymnasium contract: registration, spaces, checker, errors, seeding."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pourit_gym
from pourit_gym.env import PourEnv


def test_env_ids_registered_with_string_entry_points():
    assert pourit_gym.ENV_IDS == tuple(pourit_gym.ENV_ID_BY_MOTION.values()) and len(pourit_gym.ENV_IDS) == 3
    for motion, env_id in pourit_gym.ENV_ID_BY_MOTION.items():
        spec = gym.spec(env_id)
        assert spec.entry_point == "pourit_gym.env:PourEnv"
        assert spec.max_episode_steps == pourit_gym.MAX_EPISODE_STEPS
        assert spec.kwargs == {"motion": motion} and motion in pourit_gym.MOTION_LABELS


@pytest.mark.parametrize("env_id", pourit_gym.ENV_IDS)
def test_check_env_without_warnings(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_nan_action_raises_naming_the_value():
    env = PourEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="nan"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        env.step(np.zeros(3))
    env.close()


def test_unknown_options_raise_naming_the_value():
    with pytest.raises(ValueError, match="'wobbly'"):
        PourEnv(motion="wobbly")
    with pytest.raises(ValueError, match="'magic'"):
        PourEnv(perception="magic")
    with pytest.raises(ValueError, match="predict"):
        PourEnv(perception=object())
    with pytest.raises(ValueError, match="'nowhere'"):
        PourEnv(scene="nowhere")


def test_step_before_reset_is_an_error():
    env = PourEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4))
    env.close()


def test_reset_seed_then_reset_is_reproducible():
    """reset(seed); reset() must replay the same second episode (no re-seeding inside reset)."""
    a, b = PourEnv(), PourEnv()
    a.reset(seed=5)
    b.reset(seed=5)
    oa, _ = a.reset()
    ob, _ = b.reset()
    for k in oa:
        np.testing.assert_array_equal(oa[k], ob[k])
    a.close()
    b.close()


def test_render_returns_camera_frame():
    env = gym.make("PourIt/PourStatic-v0", render_mode="rgb_array", perception="none")
    env.reset(seed=0)
    frame = env.render()
    cam = env.unwrapped.camera
    assert frame.shape == (cam.height, cam.width, 3) and frame.dtype == np.uint8
    assert frame.std() > 10  # a scene, not a blank image
    env.close()


def test_camera_resolution_is_configurable():
    env = PourEnv(scene=pourit_gym.scene_config.SEEN.with_camera(width=96, height=64), render_mode="rgb_array")
    env.reset(seed=0)
    assert env.render().shape == (64, 96, 3)
    f = env.render_frame()
    assert f.depth.shape == f.segmentation.shape == f.liquid_mask.shape == (64, 96)
    assert env.camera.K[0, 2] == pytest.approx(96 / 2 - 0.5)
    env.close()


def test_info_every_step_is_a_consistent_account_of_the_liquid():
    env = gym.make("PourIt/PourLinear-v0", perception="none")
    _, info = env.reset(seed=1)
    scene = env.unwrapped.scene
    times = [info["time"]]
    for _ in range(3):
        _, _, _, _, info = env.step(env.action_space.sample())
        times.append(info["time"])
        parts = [info[k] for k in ("in_source", "in_flight", "in_target", "spilled")]
        assert all(0.0 <= p <= 1.0 for p in parts) and sum(parts) == pytest.approx(1.0, abs=1e-12)
        assert info["poured"] == pytest.approx(1.0 - info["in_source"], abs=1e-12)
        assert isinstance(info["is_success"], bool) and isinstance(info["perceived_valid"], bool)
        assert info["flow_rate_ml_s"] >= 0.0
    assert np.diff(times) == pytest.approx([env.unwrapped.control_dt] * 3)
    assert info["liquid"] in {x.name for x in scene.liquids} and info["source"] in {x.name for x in scene.sources}
    assert info["target"] in {x.name for x in scene.targets}
    assert info["background"] in {x.name for x in scene.backgrounds}
    distance = np.asarray(info["true_distance"])
    assert distance.shape == (2,) and (np.all(np.isnan(distance)) == (info["in_flight"] == 0))
    env.close()


def test_the_observation_carries_the_targets_mouth_not_only_its_box():
    """A necked jar's box is twice its mouth: a pourer that read the box would aim at a mouth that is not there."""
    from pourit_gym.pose_stub import PoseNoise

    env = PourEnv(scene="narrow", pose_noise=PoseNoise.exact())
    ratios = []
    for seed in range(8):
        obs, _ = env.reset(seed=seed)
        target = env.episode.target
        assert obs["target_mouth_diameter"][0] == pytest.approx(2 * target.mouth_radius, abs=1e-6)
        assert env.observation_space["target_mouth_diameter"].contains(obs["target_mouth_diameter"])
        ratios.append(obs["target_mouth_diameter"][0] / obs["target_size"][1])
    env.close()
    assert min(ratios) < 0.6 < max(ratios)  # the necked jar among them, and a flute whose mouth is its box
