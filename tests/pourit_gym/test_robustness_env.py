"""The env under real use: forked vector envs, copies and pickles, bad arguments, closed envs, bad masks."""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import pourit_gym  # noqa: F401  (registers the ids)
from pourit_gym.env import PourEnv
from pourit_gym.liquid_distance import mask_from_prediction
from pourit_gym.pose_stub import PoseNoise

ROOT = Path(__file__).resolve().parents[2]
ACTION = np.array([0.2, -0.1, 0.1, 0.5], dtype=np.float32)


def _run(code: str, timeout: float, stdin: bytes | None = None) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter: a hang becomes a failure after ``timeout`` seconds, not a stuck suite."""
    try:
        return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], input=stdin, capture_output=True,
                              cwd=ROOT, timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"hung for {timeout} s:\n{code}")


def test_forked_async_vector_envs_with_learned_perception_do_not_hang():
    """Gymnasium builds a throwaway env in the parent, then forks: the children must not inherit a dead torch
    thread pool — neither from building the model, nor from a parent that has already stepped a learned env."""
    out = _run("""
        import gymnasium as gym, numpy as np, pourit_gym
        for name, parent_steps in (("pourit", False), ("cam", True)):
            if parent_steps:  # the parent's torch pool is running when the children fork
                env = gym.make("PourIt/PourStatic-v0", perception=name)
                env.reset(seed=0); env.step(np.zeros(4)); env.close()
            envs = gym.make_vec("PourIt/PourStatic-v0", num_envs=2, vectorization_mode="async",
                                vector_kwargs={"context": "fork"}, perception=name)
            envs.reset(seed=0)
            envs.step(np.zeros((2, 4), np.float32))
            envs.close()
            print(name, "ok")
        """, timeout=150)
    assert out.returncode == 0, out.stderr.decode()[-2000:]
    assert out.stdout.decode().split() == ["pourit", "ok", "cam", "ok"]


def test_deepcopy_is_an_independent_fresh_env():
    env = gym.make("PourIt/PourStatic-v0", perception="none")
    env.reset(seed=4)
    env.step(ACTION)
    twin = copy.deepcopy(env)
    assert twin.unwrapped.sim is not env.unwrapped.sim and twin.unwrapped.spec.id == "PourIt/PourStatic-v0"
    with pytest.raises(RuntimeError, match="reset"):  # fresh: not a snapshot of the episode
        twin.unwrapped.step(ACTION)
    before = env.unwrapped.world.robot.joint_positions().copy()
    obs_twin, _ = twin.reset(seed=9)
    for _ in range(3):
        twin.step(ACTION)  # moves only the copy's arm
    assert np.array_equal(env.unwrapped.world.robot.joint_positions(), before)
    twin.close()  # and closing the copy leaves the original working
    obs, _ = env.reset(seed=9)
    assert all(np.array_equal(obs[k], obs_twin[k]) for k in obs)  # same arguments: same episodes
    env.step(ACTION)
    env.close()


def test_an_env_unpickled_in_another_process_steps_like_the_original():
    env = gym.make("PourIt/PourLinear-v0", perception="oracle", n_units=200)
    env.reset(seed=2)
    data = pickle.dumps(env)
    env.reset(seed=5)
    want = [env.step(ACTION)[0] for _ in range(3)]
    env.close()
    out = _run("""
        import pickle, sys, numpy as np
        env = pickle.loads(sys.stdin.buffer.read())
        env.reset(seed=5)
        a = np.array([0.2, -0.1, 0.1, 0.5], dtype=np.float32)
        sys.stdout.buffer.write(pickle.dumps([env.step(a)[0] for _ in range(3)]))
        """, timeout=120, stdin=data)
    assert out.returncode == 0, out.stderr.decode()[-2000:]
    got = pickle.loads(out.stdout)
    assert all(np.array_equal(g[k], w[k]) for g, w in zip(got, want) for k in w)


def test_bad_pose_noise_is_a_value_error_naming_it():
    with pytest.raises(ValueError, match="pose_noise.*'big'"):
        gym.make("PourIt/PourStatic-v0", pose_noise="big")
    PourEnv(perception="none", pose_noise=PoseNoise.exact()).close()


@pytest.mark.parametrize("action, match", [(None, "got None"), ("left", "got 'left'"), ([0, 0, 0], r"shape \(4,\)")])
def test_bad_actions_say_what_was_passed(exact_env, action, match):
    exact_env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        exact_env.step(action)


def test_a_closed_env_says_so():
    env = PourEnv(perception="none")
    with pytest.raises(RuntimeError, match=r"reset\(\) before render_frame"):
        env.render_frame()
    env.reset(seed=0)
    env.close()
    env.close()  # twice is fine
    for call in (lambda: env.reset(seed=0), lambda: env.step(ACTION), env.render_frame):
        with pytest.raises(gym.error.ClosedEnvironmentError, match="closed"):
            call()


class _Fixed:
    """A user's perception whose predict returns one fixed array."""

    def __init__(self, value) -> None:
        self.value = value

    def predict(self, rgb):
        return np.broadcast_to(np.asarray(self.value), rgb.shape[:2])


def test_masks_must_be_binary():
    shape = (4, 5)
    for ok in (np.eye(4, 5, dtype=bool), np.eye(4, 5, dtype=np.uint8), np.eye(4, 5), {"mask": np.zeros(shape, int)}):
        assert mask_from_prediction(ok, shape).dtype == bool
    assert mask_from_prediction(np.eye(4, 5), shape).sum() == 4
    with pytest.raises(ValueError, match=r"\(4, 5\).*float64.*nan"):
        mask_from_prediction(np.full(shape, np.nan), shape)
    with pytest.raises(ValueError, match=r"float32.*0\.3.*prob >= 0\.5"):
        mask_from_prediction(np.full(shape, 0.3, np.float32), shape)
    with pytest.raises(ValueError, match="255"):
        mask_from_prediction(np.full(shape, 255, np.uint8), shape)
    with pytest.raises(ValueError, match="dtype <U1"):
        mask_from_prediction(np.full(shape, "x"), shape)


@pytest.mark.parametrize("value, match", [(np.nan, "nan"), (0.7, "0.7")])
def test_a_custom_perception_returning_probabilities_or_nans_is_an_error(value, match):
    env = PourEnv(perception=_Fixed(value))
    with pytest.raises(ValueError, match=f"not binary: it holds {match}"):
        env.reset(seed=0)  # reset perceives the first frame
    env.close()
    env = PourEnv(perception=_Fixed(True))  # an all-true bool mask is the user's to give
    env.reset(seed=0)
    env.close()
