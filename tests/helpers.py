"""Shared pieces for the tests: a deterministic pour, exact poses, the small dataset, a camera over two estimated
containers."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import gymnasium as gym
import numpy as np

import pourit_gym  # noqa: F401
from policies import PoseOnlyPourer
from policies.scripted import ParsedObservation
from pourit_gym.camera import Camera
from pourit_gym.pose_stub import PoseEstimate, PoseNoise

EXACT_POSES = PoseNoise.exact()

# A small camera looking at an estimated target and a source held above it: for the mask -> distance path alone.
CAMERA = Camera(eye=np.array([1.0, 0.0, 0.5]), target=np.array([0.5, 0.0, 0.15]), fov_deg=60.0, width=128,
                height=96, near=0.05, far=3.0)
TARGET = PoseEstimate(np.array([0.5, 0.0, 0.05]), np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),
                      np.array([0.1, 0.09]), np.zeros(3), 0.0)


def tilted_source(tilt: float) -> PoseEstimate:
    """A source estimate above :data:`TARGET`, tilted by ``tilt`` about world x, its spout (NOCS x) toward -y."""
    c, s = np.cos(tilt), np.sin(tilt)
    spout, axis = np.array([0.0, -c, -s]), np.array([0.0, -s, c])
    rotation = np.stack([spout, axis, np.cross(spout, axis)], axis=1)  # NOCS axes as columns
    return PoseEstimate(np.array([0.5, 0.1, 0.3]), rotation, np.array([0.1, 0.07]), np.zeros(3), 0.0)


class OffsetPourer(PoseOnlyPourer):
    """The pose-only pourer aiming ``offset`` metres away from where it would aim (along -y)."""

    def __init__(self, offset: float) -> None:
        super().__init__()
        self.offset = offset

    def update_correction(self, observation: ParsedObservation) -> None:
        self.correction = np.array([0.0, self.offset])


def pour(env: gym.Env, policy, seed: int, on_step=None) -> dict:
    obs, info = env.reset(seed=seed)
    policy.reset()
    for _ in range(400):
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        if on_step is not None:
            on_step(env, obs, info)
        if terminated or truncated:
            break
    return info


def make_small_dataset(out: Path, workers: int) -> Path:
    """Collect the ``--small`` preset into ``out`` with the pose-only pourer driving."""
    from pourit_gym.collect import CollectConfig, collect

    collect(out, CollectConfig.small(), driver=PoseOnlyPourer, workers=workers)
    return out


def rerun_log(run: Path) -> list[dict]:
    """A training run's log without its wall-clock field: everything a rerun must give again."""
    lines = (run / "log.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k != "elapsed_s"} for line in lines]


def interrupt_training_at(monkeypatch, method_cls: type, step: int, how: str = "hard") -> None:
    """Ctrl-C during iteration ``step`` of a ``method_cls`` training: ``hard`` raises there; ``sigint`` sends the
    signal (the loop defers it). ``monkeypatch.undo()`` lets the next run train normally."""
    real = method_cls.losses

    def losses(self, model, batch, s):
        if s == step:
            if how == "hard":
                raise KeyboardInterrupt
            os.kill(os.getpid(), signal.SIGINT)
        return real(self, model, batch, s)

    monkeypatch.setattr(method_cls, "losses", losses)

