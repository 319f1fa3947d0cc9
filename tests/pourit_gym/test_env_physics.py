"""Behaviour of the simulated pour: conservation, aiming, masks, determinism, isolation."""

import cv2
import gymnasium as gym
import numpy as np
import pytest

from policies import PoseOnlyPourer
from pourit_gym.env import PourEnv
from tests.helpers import EXACT_POSES, OffsetPourer, pour


def test_liquid_is_conserved_at_every_step_of_a_full_pour():
    env = PourEnv(perception="none", pose_noise=EXACT_POSES)
    seen = []

    def check(env, obs, info):
        c = env.liquid.counts()
        assert c.in_source + c.in_flight + c.in_target + c.spilled == env.n_units
        total = info["in_source"] + info["in_flight"] + info["in_target"] + info["spilled"]
        assert total == pytest.approx(1.0, abs=1e-12)
        seen.append(info["in_flight"])

    info = pour(env, PoseOnlyPourer(), seed=3, on_step=check)
    assert max(seen) > 0 and info["poured"] > 0.3  # liquid actually moved
    env.close()


def test_aimed_pour_fills_target_and_offset_pour_spills():
    env = PourEnv(perception="none", pose_noise=EXACT_POSES)
    aimed = pour(env, PoseOnlyPourer(), seed=0)
    assert aimed["in_target"] > 0.8 * aimed["poured"] > 0.3
    assert aimed["spilled"] < 0.03
    off = pour(env, OffsetPourer(0.10), seed=0)
    assert off["spilled"] > 0.5 * off["poured"] > 0.15
    assert off["in_target"] < 0.1
    env.close()


def test_ground_truth_mask_empty_before_pouring_and_not_during():
    env = PourEnv(perception="none", pose_noise=EXACT_POSES)
    env.reset(seed=0)
    assert not env.render_frame().liquid_mask.any()
    pixels = []

    def record(env, obs, info):
        if info["in_flight"] > 0:
            pixels.append(int(env.render_frame().liquid_mask.sum()))

    pour(env, PoseOnlyPourer(), seed=0, on_step=record)
    assert pixels and max(pixels) > 20
    env.close()


def test_oracle_perceived_distance_tracks_true_distance():
    env = PourEnv(perception="oracle")
    errors = []

    def record(env, obs, info):
        if obs["liquid_distance"][2] > 0 and np.all(np.isfinite(info["true_distance"])):
            errors.append(np.linalg.norm(obs["liquid_distance"][:2] - info["true_distance"]))

    pour(env, PoseOnlyPourer(), seed=1, on_step=record)
    assert len(errors) > 5
    assert np.median(errors) < 0.02  # pose-stub noise included
    env.close()


def _rollout(env: gym.Env, seed: int, steps: int):
    obs, _ = env.reset(seed=seed)
    pol = PoseOnlyPourer()
    pol.reset()
    out = []
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(pol.act(obs))
        out.append((obs, r, env.render()))
    return out


def test_same_seed_envs_match_in_lockstep():
    a = gym.make("PourIt/PourRandom-v0", render_mode="rgb_array", perception="none")
    b = gym.make("PourIt/PourRandom-v0", render_mode="rgb_array", perception="none")
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    pa, pb = PoseOnlyPourer(), PoseOnlyPourer()
    pa.reset()
    pb.reset()
    for _ in range(60):
        oa, ra, *_ = a.step(pa.act(oa))
        ob, rb, *_ = b.step(pb.act(ob))
        for k in oa:
            np.testing.assert_array_equal(oa[k], ob[k])
        assert ra == rb
        np.testing.assert_array_equal(a.render(), b.render())
    a.close()
    b.close()


def test_two_envs_in_one_process_do_not_interfere():
    solo = gym.make("PourIt/PourLinear-v0", render_mode="rgb_array", perception="none")
    reference = _rollout(solo, seed=4, steps=25)
    solo.close()
    a = gym.make("PourIt/PourLinear-v0", render_mode="rgb_array", perception="none")
    b = gym.make("PourIt/PourStatic-v0", render_mode="rgb_array", perception="none", scene="unseen")
    oa, _ = a.reset(seed=4)
    b.reset(seed=99)
    pa = PoseOnlyPourer()
    pa.reset()
    for i in range(25):
        oa, ra, *_ = a.step(pa.act(oa))
        b.step(b.action_space.sample())
        np.testing.assert_array_equal(oa["ee_position"], reference[i][0]["ee_position"])
        np.testing.assert_array_equal(a.render(), reference[i][2])
    a.close()
    b.close()


@pytest.mark.parametrize("motion", ["linear", "random"])
def test_moving_target_moves_at_hand_speed(motion):
    env = PourEnv(motion=motion, perception="none")
    env.reset(seed=2)
    p = np.array([env.target_motion.position(t) for t in np.arange(0, 20, 0.1)])
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / 0.1
    assert 0.005 < speed.max() <= 0.045
    assert np.linalg.norm(p - p[0], axis=1).max() <= 0.15
    env.close()


def test_empty_source_replays_the_same_trajectory_without_liquid():
    """Data collection's negatives: same seed and actions, empty source -> same images minus the stream."""
    env = PourEnv(perception="none", render_mode="rgb_array")
    obs, _ = env.reset(seed=6)
    pol = PoseOnlyPourer()
    pol.reset()
    actions, full = [], []
    for _ in range(90):  # the onset is searched for slowly: the stream appears after about 4-6 s
        a = pol.act(obs)
        obs, *_ = env.step(a)
        actions.append(a)
        full.append(env.render_frame())
    env.reset(seed=6, options={"liquid_ml": 0.0})
    wet_frames = 0
    for a, f in zip(actions, full):
        _, _, _, _, info = env.step(a)
        e = env.render_frame()
        assert info["poured"] == 0.0 and not e.liquid_mask.any()
        np.testing.assert_array_equal(e.segmentation, f.segmentation)  # same robot pose, same scene
        assert not e.contents_mask.any()  # an empty source holds nothing, and nothing reached the target
        differ = np.abs(f.rgb.astype(int) - e.rgb.astype(int)).max(-1) > 0
        wet = cv2.dilate((f.liquid_mask | f.contents_mask).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        assert (differ & ~wet).mean() < 0.003  # only the liquid's pixels (stream and contents) differ
        wet_frames += f.liquid_mask.any()
    assert wet_frames > 5
    env.close()


def test_tap_scene_runs_only_when_on():
    env = PourEnv(perception="none")
    for on in (True, False):
        env.reset(seed=3, options={"tap": on})
        for _ in range(15):
            _, _, _, _, info = env.step(np.zeros(4))
        assert (info["in_flight"] > 0) == on and (env.render_frame().liquid_mask.sum() > 20) == on
        assert info["in_target"] + info["in_flight"] + info["in_source"] + info["spilled"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="'sometimes'"):
        env.reset(options={"tap": "sometimes"})
    with pytest.raises(ValueError, match="liquid_ml"):
        env.reset(options={"liquid_ml": -1.0})
    with pytest.raises(ValueError, match="'colour'"):
        env.reset(options={"colour": 1})
    env.close()
