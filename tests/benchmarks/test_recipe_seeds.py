"""benchmarks.recipe_seeds: every seed's model scored on every column, the spread, the training time from the
stages' logs, and clear errors for a missing seed or a bad column."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from benchmarks import recipe_seeds
from benchmarks.report import recipe_seeds_table
from perception.registry import shipped_checkpoint
from perception.training.recipes import RECORD_FILE


def _log(folder: Path, elapsed: list[float], init: bool = False, seed: int | None = None) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "log.jsonl").write_text("".join(json.dumps({"step": i, "elapsed_s": e}) + "\n"
                                              for i, e in enumerate(elapsed)))
    if init:
        (folder / RECORD_FILE).write_text(json.dumps({"inputs": {"init": {"path": "w/state.pt"}}}))
    if seed is not None:
        (folder / "config.json").write_text(json.dumps({"seed": seed}))


def _seed_folder(runs: Path, seed: int) -> None:
    root = runs / f"pourit_s{seed}"
    ship = shipped_checkpoint("pourit")
    root.mkdir(parents=True)
    shutil.copyfile(ship, root / "model.pt")
    shutil.copyfile(ship.with_suffix(".json"), root / "model.json")
    _log(root / "stage1_warmup", [10.0, 20.0])
    _log(root / "stage1_warmup_restart", [12.0, 25.0])
    # a branch: its warm-up's lines, then its own clock; resumed once (the clock starts again)
    _log(root / "stage1", [12.0, 25.0, 5.0, 30.0, 4.0, 8.0], init=True, seed=seed + 3)
    _log(root / "round1", [40.0])


def test_every_seed_is_scored_on_every_column_with_its_training_time(small_dataset, tmp_path, capsys):
    runs = tmp_path / "runs"
    for seed in (0, 1):
        _seed_folder(runs, seed)
    out = tmp_path / "seeds.json"
    res = recipe_seeds.main(["--seeds", "0", "1", "--runs", str(runs), "--dataset", str(small_dataset),
                             "--data-for", f"novel_probe={small_dataset}", "--limit", "4", "--json", str(out)])
    assert json.loads(out.read_text()) == json.loads(json.dumps(res))
    assert [r["seed"] for r in res["seeds"]] == [0, 1] and [r["stage1_seed"] for r in res["seeds"]] == [3, 4]
    assert res["seeds"][0]["training_s"] == 20.0 + 25.0 + 38.0 + 40.0  # the branch: 30 + 8, not its warm-up's
    # the same weights as the shipped checkpoint, on the same images: the same scores, no spread
    for row in res["seeds"]:
        assert row["scores"] == res["shipped"]["scores"]
    assert set(res["shipped"]["scores"]) == {"test_seen", "test_unseen", "validation", "novel_probe"}
    assert res["summary"]["test_seen"]["mIoU"]["std"] == 0.0
    table = recipe_seeds_table(res)
    assert "| mean ± std (2 seeds) |" in table and "| shipped (`pourit.pt`) |" in table
    assert table in capsys.readouterr().out


def test_a_missing_seed_or_a_bad_column_is_one_error_naming_it(tmp_path, capsys):
    with pytest.raises(SystemExit):
        recipe_seeds.main(["--seeds", "7", "--runs", str(tmp_path)])
    assert f"{tmp_path}/pourit_s7/model.pt" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        recipe_seeds.main(["--seeds", "0", "--runs", str(tmp_path), "--data-for", "novel=data/x"])
    err = capsys.readouterr().err
    assert "COLUMN=ROOT" in err and "'novel=data/x'" in err
    with pytest.raises(SystemExit):
        recipe_seeds.main(["--seeds", "0", "0", "--runs", str(tmp_path)])
    assert "twice" in capsys.readouterr().err


def test_columns_scores_only_the_columns_asked_for(small_dataset, tmp_path):
    """--columns validation: what a recipe is chosen on, with no test split read (the table follows the JSON)."""
    runs = tmp_path / "runs"
    _seed_folder(runs, 0)
    res = recipe_seeds.main(["--seeds", "0", "--runs", str(runs), "--dataset", str(small_dataset),
                             "--columns", "validation", "--limit", "4"])
    assert list(res["data"]) == ["validation"] and set(res["seeds"][0]["scores"]) == {"validation"}
    assert set(res["shipped"]["scores"]) == {"validation"} and set(res["summary"]) == {"validation", "training_s"}
    assert "test_seen" not in recipe_seeds_table(res)
    with pytest.raises(SystemExit):
        recipe_seeds.main(["--seeds", "0", "--runs", str(runs), "--columns", "train"])
