"""The policy plug-in and the evaluation of policies over seeded episodes."""

import numpy as np
import pytest

from policies import CallablePolicy
from policies.evaluate import evaluate, summarise, wilson_interval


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
    serial = evaluate("PourIt/PourLinear-v0", "pose-only", episodes=2, seed=3, workers=1)
    parallel = evaluate("PourIt/PourLinear-v0", "pose-only", episodes=2, seed=3, workers=2)
    for a, b in zip(serial, parallel):
        assert (a.seed, a.in_target, a.spilled, a.steps) == (b.seed, b.in_target, b.spilled, b.steps)


def test_wilson_interval():
    lo, hi = wilson_interval(14, 15)
    assert lo == pytest.approx(0.702, abs=1e-3) and hi == pytest.approx(0.988, abs=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0


def test_summary_is_the_arithmetic_of_the_episodes():
    res = evaluate("PourIt/PourStatic-v0", "pose-only", episodes=2, seed=0)
    s = summarise(res)
    k = sum(r.success for r in res)
    assert s["episodes"] == 2 and s["success_rate"] == k / 2
    assert (s["ci_low"], s["ci_high"]) == wilson_interval(k, 2) and s["ci_low"] <= s["success_rate"] <= s["ci_high"]
    assert s["mean_spilled"] == pytest.approx(np.mean([r.spilled for r in res]))
    assert s["mean_abs_volume_error"] == pytest.approx(np.mean([abs(r.in_target - r.request) for r in res]))
    assert s["mean_sim_time"] == pytest.approx(np.mean([r.steps * 0.1 for r in res]))


def test_the_failure_tracker_measures_the_first_trickle():
    """A pour starts as a trickle: two particles in the air, too few for ``info["true_distance"]`` (NaN). The
    tracker still measures where it crosses the mouth's height, so a pour that fails from its first drops is
    named by its lip and stream-model errors instead of falling through to "target motion"."""
    from types import SimpleNamespace

    from policies.failure import FailureTracker

    mouth = np.array([0.6, 0.0, 0.10])
    lip = np.array([0.6, 0.05, 0.15])  # the true lip, 5 cm above the mouth and 5 cm behind it
    # two particles that cross the mouth's height 3 cm short of the mouth centre (toward the source)
    trickle = np.array([[0.6, 0.03, 0.12], [0.6, 0.03, 0.08]])
    axes = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # spout toward -y
    env = SimpleNamespace(
        true_target_mouth=lambda: mouth.copy(),
        episode=SimpleNamespace(target=SimpleNamespace(mouth_radius=0.025)),
        liquid=SimpleNamespace(flying_positions=lambda: trickle, spout=lambda pos, R: (None, lip, None, None)),
        world=SimpleNamespace(robot=SimpleNamespace(held_pose=lambda: (np.zeros(3), np.eye(3)))),
        pose_estimates=lambda: {"source": SimpleNamespace(position=np.array([0.6, 0.09, 0.10]), rotation=axes,
                                                          size=np.array([0.1, 0.08]))},
    )
    tracker = FailureTracker()
    for k in range(5):  # a moving mouth: it travels 4 cm, farther than its radius
        mouth[0] = 0.6 + 0.01 * k
        trickle[:, 0] = mouth[0]
        tracker.observe(env, {"time": 1.0 + 0.1 * k, "in_flight": 2, "spilled": 0.001 * k,
                              "true_distance": np.array([np.nan, np.nan])})
    diag = tracker.diagnostics()
    assert np.isfinite(diag["lip_error_cm"]) and np.isfinite(diag["model_error_cm"])
    lead = 100 * 0.35 * np.sqrt(2 * 0.05 / 9.81)  # the nominal model's landing from the true lip (cm)
    assert diag["model_error_cm"] == pytest.approx(3.0 - (5.0 - lead), abs=0.05)
    failed = {"is_success": False, "spilled": 0.05, "in_target": 0.4}
    assert tracker.cause(failed, truncated=False) in ("pose error", "stream-model error")


def test_failures_are_named_by_their_cause():
    from policies.failure import CAUSES, FailureTracker

    tracker = FailureTracker()
    ok = {"is_success": True, "spilled": 0.0, "in_target": 0.7}
    assert tracker.cause(ok, truncated=False) == ""
    short = {"is_success": False, "spilled": 0.01, "in_target": 0.3}
    assert tracker.cause(short, truncated=False) == "short pour"
    assert tracker.cause(short, truncated=True) == "time-out"
    spill = {"is_success": False, "spilled": 0.2, "in_target": 0.4}
    tracker.onset_spill = 0.15  # most of it in the first second of flow
    assert tracker.cause(spill, truncated=False) == "onset spill"
    tracker.onset_spill = 0.01
    tracker.lip_errors, tracker.model_errors = [0.04, 0.05], [0.01]
    assert tracker.cause(spill, truncated=False) == "pose error"
    tracker.lip_errors, tracker.model_errors = [0.005], [-0.06, -0.05]
    assert tracker.cause(spill, truncated=False) == "stream-model error"
    res = evaluate("PourIt/PourStatic-v0", "pose-only", episodes=2, seed=0)
    for r in res:
        assert (r.failure == "") == r.success and (r.failure in CAUSES or r.success)
        assert set(r.diagnostics) == {"onset_spill", "lip_error_cm", "model_error_cm", "mouth_travel_cm"}
    counts = summarise(res)["failures"]
    assert sum(counts.values()) == sum(not r.success for r in res)
