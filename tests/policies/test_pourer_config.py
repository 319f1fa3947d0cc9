"""Controller settings replaced for one run (an A/B of a PourerConfig field), from the API and the Tab. 3 CLI."""

import json

import pytest

from benchmarks import pouring_success
from benchmarks.pouring_success import parse_settings
from policies.evaluate import evaluate, make_policy, pourer_config

STATIC = "PourIt/PourStatic-v0"


def test_a_setting_replaces_the_default_and_bad_ones_are_named():
    cfg = pourer_config(5.0, {"bias_gain": 0.5, "fill_window": 4.0, "onset_tilt_back": False})
    assert (cfg.control_hz, cfg.bias_gain, cfg.fill_window, cfg.onset_tilt_back) == (5.0, 0.5, 4, False)
    assert isinstance(cfg.fill_window, int)
    assert make_policy("servo", 10.0, {"bias_gain": 0.5}).config.bias_gain == 0.5
    for bad, named in (({"bias_gian": 0.5}, "'bias_gian'"), ({"control_hz": 5}, "'control_hz'"),
                       ({"bias_gain": "high"}, "bias_gain"), ({"bias_gain": float("nan")}, "bias_gain"),
                       ({"onset_tilt_back": 1}, "onset_tilt_back"), ({"fill_window": 2.5}, "fill_window"),
                       ({"dry_reading_decay": -1.0}, "dry_reading_decay")):
        with pytest.raises(ValueError, match=named):
            make_policy("servo", 10.0, bad)
    with pytest.raises(ValueError, match="entry point"):
        make_policy("policies.scripted:VisualServoPourer", 10.0, {"bias_gain": 0.5})


def test_a_setting_reaches_the_episodes_in_worker_processes():
    # a 1 s time limit stops the pour early: the episode differs from the default one, the same in both ways of
    # running it
    default = evaluate(STATIC, "pose-only", episodes=1, seed=2)[0]
    short = evaluate(STATIC, "pose-only", episodes=1, seed=2, policy_config={"time_limit": 1.0})[0]
    pooled = evaluate(STATIC, "pose-only", episodes=1, seed=2, workers=2, policy_config={"time_limit": 1.0})[0]
    assert short.poured < default.poured
    assert (short.poured, short.steps) == (pooled.poured, pooled.steps)


def test_the_cli_parses_records_and_checks_settings(tmp_path, capsys):
    assert parse_settings(["bias_gain=0.5", "onset_tilt_back=false", "x=word"], "--f") == \
        {"bias_gain": 0.5, "onset_tilt_back": False, "x": "word"}
    for bad, named in ((["bias_gain"], "KEY=VALUE"), (["a=1", "a=2"], "twice")):
        with pytest.raises(ValueError, match=named):
            parse_settings(bad, "--f")
    out = pouring_success.main(["--episodes", "1", "--methods", "pose-only", "--motions", "static", "--workers", "1",
                                "--pourer-config", "time_limit=1.0", "--json", str(tmp_path / "t.json")])
    assert out["pourer_config"] == {"time_limit": 1.0}
    assert json.loads((tmp_path / "t.json").read_text())["pourer_config"] == {"time_limit": 1.0}
    assert "pourer settings time_limit=1.0" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        pouring_success.main(["--episodes", "1", "--methods", "pose-only", "--pourer-config", "bias_gian=0.5"])
    assert "'bias_gian'" in capsys.readouterr().err


def test_runs_under_other_settings_do_not_merge_and_like_ones_keep_theirs(tmp_path):
    for name, extra in (("a", ["--methods", "pose-only"]), ("b", ["--methods", "true-distance"]),
                        ("c", ["--methods", "true-distance", "--pourer-config", "time_limit=1.0"]),
                        ("d", ["--methods", "pose-only", "--pourer-config", "time_limit=1.0"])):
        pouring_success.main(["--episodes", "1", "--motions", "static", "--workers", "1", *extra,
                              "--json", str(tmp_path / f"{name}.json")])
    with pytest.raises(ValueError, match="pourer_config"):
        pouring_success.merge([tmp_path / "a.json", tmp_path / "c.json"])
    assert "pourer_config" not in pouring_success.merge([tmp_path / "a.json", tmp_path / "b.json"])
    assert pouring_success.merge([tmp_path / "c.json", tmp_path / "d.json"])["pourer_config"] == {"time_limit": 1.0}


def test_pourit_evaluate_takes_the_settings_too(tmp_path, capsys):
    from benchmarks.cli import main

    out = tmp_path / "e.jsonl"
    assert main(["evaluate", "--policy", "pose-only", "--perception", "none", "--episodes", "1", "--seed", "2",
                 "--workers", "1", "--pourer-config", "time_limit=1.0", "--out", str(out)]) == 0
    short = json.loads(out.read_text().splitlines()[0])
    assert short["poured"] == evaluate(STATIC, "pose-only", 1, seed=2, policy_config={"time_limit": 1.0})[0].poured
    assert main(["evaluate", "--policy", "servo", "--perception", "none", "--episodes", "1",
                 "--pourer-config", "bias_gian=0.5"]) == 2
    assert "'bias_gian'" in capsys.readouterr().err
