"""One key per model, everywhere: the env, both benchmarks and the CLI load the same checkpoint for ``pourit`` and
pour the same episode with it; removed keys fail naming their replacement; a user's policy runs by entry point."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import pytest

from benchmarks import pouring_success, segmentation
from benchmarks.cli import main
from perception.registry import MODELS, POURIT, RENAMED, learned_models, shipped_checkpoint
from policies.evaluate import TIMING_FIELDS, make_policy
from pourit_gym.perception_adapter import PERCEPTION_NAMES

ROOT = Path(__file__).resolve().parents[2]
needs_pourit = pytest.mark.skipif(not shipped_checkpoint(POURIT).is_file(), reason="no shipped PourIt! checkpoint")


@needs_pourit
def test_env_segmentation_and_pouring_benchmarks_load_the_same_pourit_checkpoint():
    env = gym.make("PourIt/PourStatic-v0", perception="pourit")
    in_env = env.unwrapped.perception.model.checkpoint
    env.close()
    in_segmentation = segmentation.make_segmenter("pourit", {}).checkpoint
    row = pouring_success.METHODS["pourit"]  # the row's perception is what the benchmark's envs are made with
    env = gym.make("PourIt/PourStatic-v0", perception=row.perception)
    in_pouring = env.unwrapped.perception.model.checkpoint
    env.close()
    assert in_env == in_segmentation == in_pouring == shipped_checkpoint("pourit")
    assert json.loads(in_env.with_suffix(".json").read_text())["method"] == MODELS["pourit"].method == "pourit_st"
    assert row.policy == "servo" and "pourit" in pouring_success.DEFAULT_METHODS
    assert "pourit" in segmentation.DEFAULT_METHODS


@needs_pourit
@pytest.mark.slow  # CI's 15-minute budget: run with --runslow
def test_cli_evaluate_pours_the_episode_the_pouring_benchmark_pours(tmp_path, capsys):
    seed = 4
    assert main(["evaluate", "--perception", "pourit", "--motion", "static", "--episodes", "1", "--seed", str(seed),
                 "--workers", "1", "--out", str(tmp_path / "cli.jsonl")]) == 0
    pouring_success.main(["--methods", "pourit", "--motions", "static", "--episodes", "1", "--seed", str(seed),
                          "--workers", "1", "--episodes-out", str(tmp_path / "bench.jsonl")])
    (cli,) = [json.loads(line) for line in (tmp_path / "cli.jsonl").read_text().splitlines()]
    (bench,) = [json.loads(line) for line in (tmp_path / "bench.jsonl").read_text().splitlines()]
    assert (bench.pop("method"), bench.pop("motion")) == ("pourit", "static")
    for record in (cli, bench):
        for key in TIMING_FIELDS:
            record.pop(key)
    assert cli == bench and cli["seed"] == seed and cli["steps"] > 10


@pytest.mark.parametrize("old, new", sorted(RENAMED.items()))
def test_a_removed_key_fails_in_one_line_naming_its_replacement(old, new, capsys):
    flag = "--policy" if new == "pose-only" else "--perception"
    assert main(["evaluate", flag, old, "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{old!r} was renamed: use {new!r}" in err[0]
    with pytest.raises(ValueError, match=f"use '{new}'"):
        pouring_success.check_methods([old])


def test_scene_is_the_asset_set_and_motion_the_target_motion(capsys):
    assert main(["evaluate", "--scene", "linear", "--episodes", "1"]) == 2
    assert "use --motion linear" in capsys.readouterr().err
    assert main(["evaluate", "--scene", "no_such_scene", "--episodes", "1"]) == 2
    assert "no_such_scene" in capsys.readouterr().err


def test_rows_and_choices_come_from_the_registry():
    assert set(pouring_success.METHODS) == {"pose-only"} | (set(MODELS) - {"none"})
    assert set(segmentation.SEGMENTERS) == set(learned_models()) | {"flow"}
    for key in MODELS:  # every key is a valid env perception
        assert key in PERCEPTION_NAMES


POLICY_MODULE = '''
import os
from pathlib import Path

import numpy as np

class Tilt:
    """A policy defined outside the package: tilts a little, then stops."""

    def __init__(self, control_hz):
        self.control_hz, self.t = control_hz, 0

    def reset(self):
        self.t = 0

    def act(self, obs):
        self.t += 1
        return np.array([0, 0, 0, 0.3 if self.t < 20 else -0.5], dtype=np.float32)

def make_policy(control_hz=10.0):
    (Path(os.environ["POLICY_MARKS"]) / str(os.getpid())).write_text(str(control_hz))  # who built one
    return Tilt(control_hz)

def not_a_policy():
    return 42
'''


def _user_package(tmp_path: Path) -> dict:
    pkg = tmp_path / "mypkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "module.py").write_text(textwrap.dedent(POLICY_MODULE))
    (tmp_path / "marks").mkdir()
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)]),
            "POLICY_MARKS": str(tmp_path / "marks")}


@pytest.mark.slow  # CI's 15-minute budget: run with --runslow
def test_a_policy_defined_outside_the_package_runs_with_two_workers(tmp_path):
    env = _user_package(tmp_path)
    out = tmp_path / "eps.jsonl"
    proc = subprocess.run([sys.executable, "-m", "benchmarks.cli", "evaluate", "--policy", "mypkg.module:make_policy",
                           "--perception", "none", "--episodes", "2", "--workers", "2", "--out", str(out)],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["seed"] for r in rows] == [0, 1]
    assert all(r["steps"] == 200 for r in rows)  # it tilts a little and never sets the source back: the time limit
    marks = list((tmp_path / "marks").iterdir())  # built in the parent (the check) and in each worker process
    assert len(marks) == 3 and all(m.read_text() == "10.0" for m in marks)
    bad = subprocess.run([sys.executable, "-m", "benchmarks.cli", "evaluate", "--policy", "mypkg.module:not_a_policy",
                          "--episodes", "1"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "not_a_policy" in bad.stderr


def test_make_policy_takes_names_and_entry_points():
    assert type(make_policy("servo")).__name__ == "VisualServoPourer"
    with pytest.raises(ValueError, match="does not resolve"):
        make_policy("mypkg_missing.module:make_policy")
    with pytest.raises(ValueError, match="unknown policy 'teleport'"):
        make_policy("teleport")
