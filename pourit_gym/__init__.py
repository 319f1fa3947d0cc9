"""PourIt! gym: vision-based robotic pouring in PyBullet (ICCV 2023's PourIt!, simulated).

Importing the package registers the environments listed in :data:`ENV_IDS`.
"""

from gymnasium.envs.registration import register

from .env import Frame, PourEnv
from .scene_config import SceneConfig, load_scene_file

ENV_IDS = ("PourIt/PourStatic-v0", "PourIt/PourLinear-v0", "PourIt/PourRandom-v0")
MAX_EPISODE_STEPS = 200

for _env_id, _motion in zip(ENV_IDS, ("static", "linear", "random")):
    register(
        id=_env_id,
        entry_point="pourit_gym.env:PourEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
        kwargs={"motion": _motion},
    )

__all__ = ["ENV_IDS", "MAX_EPISODE_STEPS", "Frame", "PourEnv", "SceneConfig", "load_scene_file"]
