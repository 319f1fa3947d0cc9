"""The Tab. 3 benchmark, the demo's overlay and the PPO example, on tiny budgets."""

import json

import cv2
import numpy as np
import pytest

from benchmarks import pouring_success
from benchmarks.pouring_success import METHODS, markdown, run_table


def test_table_has_every_cell_and_the_markdown_layout():
    table, records = run_table(["pose-only", "oracle"], ["static"], episodes=1, seed=3, workers=1)
    assert set(table) == {"pose-only", "oracle"} and set(table["oracle"]) == {"static"}
    assert {r["method"] for r in records} == {"pose-only", "oracle"} and all(r["seed"] == 3 for r in records)
    md = markdown(table, ["static"], 1, 3)
    assert METHODS["pose-only"].label in md and "Static" in md and "Wilson" in md
    assert "Failures by cause" in md and "stream-model error" in md
    assert set(table["oracle"]["static"]["failures"]) >= {"onset spill", "pose error", "time-out"}
    with pytest.raises(ValueError, match="'telepathy'"):
        run_table(["telepathy"], ["static"], 1)
    with pytest.raises(ValueError, match="'sideways'"):
        run_table(["oracle"], ["sideways"], 1)


def test_main_writes_json_markdown_and_episodes(tmp_path, capsys):
    out = pouring_success.main(["--episodes", "1", "--methods", "pose-only", "--motions", "linear", "--workers", "1",
                                "--json", str(tmp_path / "t.json"), "--episodes-out", str(tmp_path / "e.jsonl")])
    assert out["table"]["pose-only"]["linear"]["episodes"] == 1
    assert json.loads((tmp_path / "t.json").read_text())["episodes"] == 1
    assert "Dym.(L)" in (tmp_path / "t.md").read_text()
    rows = [json.loads(line) for line in (tmp_path / "e.jsonl").read_text().splitlines()]
    assert len(rows) == 1 and rows[0]["method"] == "pose-only" and rows[0]["motion"] == "linear"
    r = rows[0]
    assert r["volume_error"] == pytest.approx(r["in_target"] - r["request"])
    assert r["success"] == (out["table"]["pose-only"]["linear"]["success_rate"] == 1.0)
    assert 0 <= r["spilled"] <= r["poured"] <= 1 and r["wall_time"] > 0


def test_demo_overlays_the_perception_score_map(tmp_path):
    from benchmarks.demo import record_demo

    path = record_demo("PourIt/PourStatic-v0", tmp_path / "d.png", seed=0, policy="servo", perception="flow")
    strip = cv2.imread(str(path))[..., ::-1]
    assert strip.shape == (512, 6 * 512, 3)  # six frames, each the 256² camera image at 2×
    colours = {tuple(c) for c in strip.reshape(-1, 3)[::7].tolist()}
    assert (255, 60, 60) in colours  # the true particles, projected
    assert (0, 255, 255) in colours  # the outline of the mask the env used
    raw = strip[:, :512]  # the first frame, before any liquid: no overlay
    assert not np.any(np.all(raw == (255, 60, 60), axis=-1))
    with pytest.raises(ValueError, match="gif"):
        record_demo("PourIt/PourStatic-v0", tmp_path / "d.gif")


def test_ppo_example_trains_and_plugs_into_the_evaluation(tmp_path):
    pytest.importorskip("stable_baselines3")
    from benchmarks import train_ppo

    res = train_ppo.main(["--timesteps", "64", "--n-steps", "32", "--eval-episodes", "1", "--out", str(tmp_path)])
    assert (tmp_path / "model.zip").is_file() and res["ppo"]["episodes"] == 1 and res["servo"]["episodes"] == 1


def test_runs_merge_into_one_table(tmp_path):
    for m in ("pose-only", "oracle"):
        pouring_success.main(["--episodes", "1", "--methods", m, "--motions", "static", "--workers", "1",
                              "--json", str(tmp_path / f"{m}.json"), "--episodes-out", str(tmp_path / f"{m}.jsonl")])
    merged = pouring_success.main(["--merge", str(tmp_path / "oracle.json"), str(tmp_path / "pose-only.json"),
                                   "--json", str(tmp_path / "all.json")])
    assert list(merged["table"]) == ["pose-only", "oracle"] and "paired" not in merged  # in the usual order
    assert pouring_success.METHODS["oracle"].label in (tmp_path / "all.md").read_text()
    # with the runs' episodes, every merged row is compared with the references, as one run would have
    runs = [tmp_path / f"{m}.json" for m in ("pose-only", "oracle")]
    episodes = [tmp_path / f"{m}.jsonl" for m in ("pose-only", "oracle")]
    both = pouring_success.merge(runs, tmp_path / "both.json", episodes, tmp_path / "both.jsonl")
    # the command it records reproduces the merge, outputs included
    assert both["command"].endswith(f"--json {tmp_path / 'both.json'} --episodes-out {tmp_path / 'both.jsonl'}")
    records = [json.loads(line) for p in episodes for line in p.read_text().splitlines()]
    assert both["paired"] == pouring_success.paired_comparisons(records) and both["paired"]["pose-only"]["oracle"]
    assert (tmp_path / "both.jsonl").read_text().splitlines() == [json.dumps(r) for r in records]
    with pytest.raises(ValueError, match="do not hold"):
        pouring_success.merge(runs, None, episodes[:1])  # the oracle row's episodes are missing
    with pytest.raises(ValueError, match="more than one run"):
        pouring_success.merge([runs[0], runs[0]])
    pouring_success.main(["--episodes", "2", "--methods", "pose-only", "--motions", "static", "--workers", "1",
                          "--json", str(tmp_path / "two.json")])
    with pytest.raises(ValueError, match="episodes, seed"):
        pouring_success.merge([tmp_path / "two.json", tmp_path / "oracle.json"])


def test_a_merge_of_runs_on_two_machines_names_each_with_its_rows(tmp_path):
    """A row re-run later on another machine: the merged table names both machines and which rows each ran."""
    cell = {"episodes": 1, "success_rate": 1.0, "ci_low": 0.2, "ci_high": 1.0, "mean_spilled": 0.0,
            "mean_in_target": 0.6, "failures": {}}
    runs = []
    for name, rows in (("machine A", ["pose-only", "oracle"]), ("machine B", ["pourit"])):
        run = {"episodes": 1, "seed": 0, "scene": "seen", "perception_hz": None, "machine": name, "workers": 1,
               "command": f"run on {name}", "elapsed_s": 1.0, "table": {m: {"static": cell} for m in rows}}
        runs.append(tmp_path / f"{name[-1]}.json")
        runs[-1].write_text(json.dumps(run))
    merged = pouring_success.merge(runs)
    assert merged["machine"] == "machine A (pose-only, oracle); machine B (pourit)"
    assert pouring_success.merge(runs[:1])["machine"] == "machine A"


def test_paired_comparisons_pair_the_same_seed_and_motion():
    """Synthetic records: pourit wins seeds 0-2 of static where pose-only fails; oracle wins everything."""
    records = []
    for motion in ("static", "linear"):
        for seed in range(5):
            records += [{"method": "pose-only", "motion": motion, "seed": seed, "success": seed >= 3},
                        {"method": "pourit", "motion": motion, "seed": seed,
                         "success": motion == "static" or seed >= 3},
                        {"method": "oracle", "motion": motion, "seed": seed, "success": True}]
    paired = pouring_success.paired_comparisons(records[::-1])  # order does not matter: pairs are by seed
    static = paired["pourit"]["pose-only"]["static"]
    assert (static["both"], static["row_only"], static["reference_only"], static["neither"]) == (2, 3, 0, 0)
    assert static["p_value"] == 0.25 and static["difference"] == 0.6
    pooled = paired["pourit"]["pose-only"]["all"]
    assert pooled["n"] == 10 and pooled["row_only"] == 3 and pooled["reference_only"] == 0
    assert paired["pose-only"]["oracle"]["all"]["reference_only"] == 6
    assert "pose-only" not in paired["pose-only"] and "oracle" not in paired["oracle"]
    md = pouring_success.paired_table(paired)
    assert "**-60.0**" in md and "p = 0.031" in md  # pose-only vs oracle, 10 pairs: 6 discordant, one way: 2 · 0.5^6
