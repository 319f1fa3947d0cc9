"""The policy plug-in, evaluation and the command line."""

import json
import subprocess
import sys

import numpy as np
import pytest

from policies import CallablePolicy
from policies.evaluate import evaluate, summarise, wilson_interval
from pourit_gym.cli import main


def test_callable_policy_accepts_functions_and_sb3_style_models():
    p = CallablePolicy(lambda obs: np.zeros(4))
    assert p.act({}).shape == (4,)

    class FakeModel:
        def predict(self, obs, deterministic=True):
            return np.ones(4), None

    assert np.all(CallablePolicy(FakeModel()).act({}) == 1)
    with pytest.raises(ValueError, match="shape"):
        CallablePolicy(lambda obs: np.zeros(3)).act({})


def test_plugged_in_controller_runs_an_episode():
    still = CallablePolicy(lambda obs: np.zeros(4, dtype=np.float32))
    res = evaluate("PourIt/PourStatic-v0", still, episodes=1, seed=0)
    assert res[0].steps == 200 and res[0].poured == 0 and not res[0].success


def test_parallel_evaluation_matches_serial():
    serial = evaluate("PourIt/PourLinear-v0", "pose_only", episodes=2, seed=3, workers=1)
    parallel = evaluate("PourIt/PourLinear-v0", "pose_only", episodes=2, seed=3, workers=2)
    for a, b in zip(serial, parallel):
        assert (a.seed, a.in_target, a.spilled, a.steps) == (b.seed, b.in_target, b.spilled, b.steps)


def test_wilson_interval():
    lo, hi = wilson_interval(14, 15)
    assert lo == pytest.approx(0.702, abs=1e-3) and hi == pytest.approx(0.988, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0


def test_summary_fields():
    s = summarise(evaluate("PourIt/PourStatic-v0", "pose_only", episodes=1, seed=0))
    assert set(s) >= {"success_rate", "ci_low", "ci_high", "mean_spilled"}


def test_help_lists_the_subcommands():
    out = subprocess.run([sys.executable, "-m", "pourit_gym.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for cmd in ("bench", "evaluate", "demo", "speed"):
        assert cmd in out.stdout


def test_user_errors_are_one_line(capsys, tmp_path):
    assert main(["evaluate", "--policy", "teleport", "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "teleport" in err[0]
    assert main(["evaluate", "--scene-file", str(tmp_path / "none.json")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["bench", "--episodes", "0"]) == 2


def test_evaluate_writes_json_lines(tmp_path):
    out = tmp_path / "eps.jsonl"
    assert (
        main(
            [
                "evaluate",
                "--policy",
                "pose_only",
                "--perception",
                "none",
                "--episodes",
                "2",
                "--workers",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["seed"] for r in rows] == [0, 1]
    assert {"success", "poured", "spilled", "volume_error", "wall_time"} <= set(rows[0])


@pytest.mark.slow
def test_bench_prints_the_table(capsys, tmp_path):
    assert main(["bench", "--episodes", "2", "--workers", "2", "--json", str(tmp_path / "b.json")]) == 0
    out = capsys.readouterr().out
    assert "Dym.(R)" in out and "Pose only" in out and "PourIt! feedback" in out
    assert json.loads((tmp_path / "b.json").read_text())["episodes"] == 2


@pytest.mark.slow
def test_demo_writes_a_video(tmp_path):
    assert main(["demo", "--video", str(tmp_path / "d.mp4")]) == 0
    assert (tmp_path / "d.mp4").stat().st_size > 10_000


def test_servo_drops_outliers_and_integrates_the_median():
    from dataclasses import replace

    from policies.scripted import ParsedObservation, PourerConfig, VisualServoPourer

    z = np.zeros(3)
    base = ParsedObservation(z, 1.0, 0.5, 0.5, z, np.eye(3), np.ones(2), z, np.eye(3), np.ones(2), z,
                             np.zeros(2), True)
    pol = VisualServoPourer(PourerConfig(servo_gain=0.5, servo_window=3, servo_outlier=0.08))
    pol.phase = "pour"
    pol.update_correction(replace(base, distance=np.array([0.0, 0.02])))
    assert pol.correction == pytest.approx([0.0, 0.01])
    pol.update_correction(replace(base, distance=np.array([0.0, 0.5])))  # a false detection far away: ignored
    assert pol.correction == pytest.approx([0.0, 0.01])
    pol.update_correction(replace(base, distance=np.array([0.0, 0.06])))  # median of (0.02, 0.06) = 0.04
    assert pol.correction == pytest.approx([0.0, 0.03])
    pol.update_correction(replace(base, distance=np.array([0.0, -0.07]), distance_valid=False))  # no stream
    assert pol.correction == pytest.approx([0.0, 0.03])
    pol.reset()
    assert pol.correction == pytest.approx([0.0, 0.0]) and pol.phase == "approach"
