"""Recipes: grouped stage configs with "extends" (each the flat config it replaced), one recipe per shipped model,
the provenance in the shipped checkpoints' JSON, and ``pourit reproduce`` (dry run, errors, skip and resume)."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest

from benchmarks.cli import main
from perception.methods.self_training import CamSelfTraining
from perception.registry import MODELS, learned_models, recipe_path, shipped_checkpoint
from perception.training.config import DEFAULT_CONFIG, GROUPS, PROVENANCE_KEYS, STAGE_CONFIGS, TOP_LEVEL, TrainConfig
from perception.training.recipes import RECORD_FILE, load_recipe, plan, recipe_for, reproduce
from perception.training.state import RESUME_FILE, TrainingInterrupted
from tests.helpers import interrupt_training_at

OLD_CONFIGS = {  # perception/configs/*.json before the recipes (git show b1ee5ab:perception/configs/NAME.json)
    "pourit_cnn": {
        'method': 'pourit', 'backbone': 'cnn_s4', 'last_stride': 1, 'third_stride': 1, 'image_size': 128,
        'roi': True, 'roi_margin': 0.01, 'pooling': 'topk', 'topk_fraction': 0.05, 'batch_size': 8,
        'iterations': 2400, 'warmup_iterations': 1000, 'lr_warmup_iterations': 50, 'lr_backbone': 0.0004,
        'lr_head': 0.004, 'weight_decay': 0.01, 'poly_power': 0.9, 'contrast_eps': 0.7, 'use_pos': True,
        'use_neg': True, 'contrast_weight': 0.1, 'eval_every': 300, 'eval_images': 96, 'threads': 1,
        'paired_batches': True, 'seed': 0, 'shared_pair_augment': True, 'colour_augment': 1.0,
        'flip_equivariance': 1.0, 'select': 'best_validation',
    },
    "pourit_st_cnn": {
        'method': 'pourit_st', 'backbone': 'cnn_s4', 'last_stride': 1, 'third_stride': 1, 'image_size': 128,
        'roi': True, 'roi_margin': 0.01, 'pooling': 'topk', 'topk_fraction': 0.05, 'batch_size': 8,
        'iterations': 1200, 'warmup_iterations': 0, 'lr_warmup_iterations': 50, 'lr_backbone': 0.0004,
        'lr_head': 0.004, 'weight_decay': 0.01, 'poly_power': 0.9, 'contrast_eps': 0.7, 'use_pos': True,
        'use_neg': True, 'contrast_weight': 0.1, 'eval_every': 100, 'eval_images': 96, 'threads': 1,
        'paired_batches': True, 'seed': 0, 'shared_pair_augment': True, 'colour_augment': 1.0,
        'flip_equivariance': 0.0, 'select': 'best_validation', 'decoder_stride': 2, 'pseudo_low': 0.1,
        'pseudo_high': 0.3, 'par_colour_scale': 0.15, 'student_init': 'teacher',
        'teacher_checkpoint': 'runs/pourit_cnn/model.pt',
    },
    "pourit_st_round4_cnn": {
        'method': 'pourit_st', 'backbone': 'cnn_s4', 'last_stride': 1, 'third_stride': 1, 'image_size': 128,
        'roi': True, 'roi_margin': 0.01, 'pooling': 'topk', 'topk_fraction': 0.05, 'batch_size': 8,
        'iterations': 1200, 'warmup_iterations': 0, 'lr_warmup_iterations': 50, 'lr_backbone': 0.0004,
        'lr_head': 0.004, 'weight_decay': 0.01, 'poly_power': 0.9, 'contrast_eps': 0.7, 'use_pos': True,
        'use_neg': True, 'contrast_weight': 0.1, 'eval_every': 100, 'eval_images': 96, 'threads': 1,
        'paired_batches': True, 'seed': 0, 'shared_pair_augment': True, 'colour_augment': 1.0,
        'flip_equivariance': 0.0, 'select': 'best_validation', 'decoder_stride': 2, 'pseudo_low': 0.1,
        'pseudo_high': 0.3, 'par_colour_scale': 0.15, 'par_resolution': 1.0, 'student_init': 'teacher',
        'teacher_checkpoint': 'runs/pourit_cnn/model.pt',
    },
    "cam_st_cnn": {
        'method': 'cam_st', 'backbone': 'cnn_s4', 'last_stride': 1, 'third_stride': 1, 'image_size': 128,
        'roi': True, 'roi_margin': 0.01, 'pooling': 'topk', 'topk_fraction': 0.05, 'batch_size': 8,
        'iterations': 1200, 'warmup_iterations': 0, 'lr_warmup_iterations': 50, 'lr_backbone': 0.0004,
        'lr_head': 0.004, 'weight_decay': 0.01, 'poly_power': 0.9, 'contrast_eps': 0.7, 'use_pos': True,
        'use_neg': True, 'contrast_weight': 0.1, 'eval_every': 100, 'eval_images': 96, 'threads': 1,
        'paired_batches': True, 'seed': 0, 'shared_pair_augment': True, 'colour_augment': 1.0,
        'flip_equivariance': 0.0, 'select': 'best_validation', 'decoder_stride': 2, 'pseudo_low': 0.1,
        'pseudo_high': 0.3, 'par_colour_scale': 0.15, 'student_init': 'teacher',
        'teacher_checkpoint': 'runs/cam_cnn/model.pt',
    },
    "cam_st_round4_cnn": {
        'method': 'cam_st', 'backbone': 'cnn_s4', 'last_stride': 1, 'third_stride': 1, 'image_size': 128,
        'roi': True, 'roi_margin': 0.01, 'pooling': 'topk', 'topk_fraction': 0.05, 'batch_size': 8,
        'iterations': 1200, 'warmup_iterations': 0, 'lr_warmup_iterations': 50, 'lr_backbone': 0.0004,
        'lr_head': 0.004, 'weight_decay': 0.01, 'poly_power': 0.9, 'contrast_eps': 0.7, 'use_pos': True,
        'use_neg': True, 'contrast_weight': 0.1, 'eval_every': 100, 'eval_images': 96, 'threads': 1,
        'paired_batches': True, 'seed': 0, 'shared_pair_augment': True, 'colour_augment': 1.0,
        'flip_equivariance': 0.0, 'select': 'best_validation', 'decoder_stride': 2, 'pseudo_low': 0.1,
        'pseudo_high': 0.3, 'par_colour_scale': 0.15, 'par_resolution': 1.0, 'student_init': 'teacher',
        'teacher_checkpoint': 'runs/cam_cnn/model.pt',
    },
    "supervised_cnn": {
        'method': 'supervised', 'backbone': 'cnn_s4', 'last_stride': 1, 'third_stride': 1, 'image_size': 128,
        'roi': True, 'roi_margin': 0.01, 'pooling': 'topk', 'topk_fraction': 0.05, 'batch_size': 8,
        'iterations': 2400, 'warmup_iterations': 0, 'lr_warmup_iterations': 50, 'lr_backbone': 0.0004,
        'lr_head': 0.004, 'weight_decay': 0.01, 'poly_power': 0.9, 'contrast_eps': 0.7, 'use_pos': True,
        'use_neg': True, 'contrast_weight': 0.1, 'eval_every': 300, 'eval_images': 96, 'threads': 1,
        'paired_batches': True, 'seed': 0, 'shared_pair_augment': True, 'colour_augment': 1.0,
        'flip_equivariance': 0.0, 'select': 'best_validation', 'decoder_stride': 2,
    },
    "pourit_b0": {
        'method': 'pourit', 'backbone': 'mit_b0', 'last_stride': 1, 'third_stride': 1, 'image_size': 128,
        'roi': True, 'roi_margin': 0.01, 'pooling': 'max', 'topk_fraction': 0.05, 'batch_size': 8,
        'iterations': 2400, 'warmup_iterations': 1500, 'lr_warmup_iterations': 50, 'lr_backbone': 0.0004,
        'lr_head': 0.004, 'weight_decay': 0.01, 'poly_power': 0.9, 'contrast_eps': 0.7, 'use_pos': True,
        'use_neg': True, 'contrast_weight': 0.1, 'eval_every': 300, 'eval_images': 96, 'threads': 1,
        'paired_batches': True, 'seed': 0,
    },
}


# stage configs whose settings moved or changed since the flat files: the old pourit_cnn is cam's stage 1 now
# (cam_cnn.json, method cam); pourit's stage 1 pools the top 25 % of locations and its stage 2 labels the source's
# estimated body background (docs/experiments.md); cam's stage 2 does not
MOVED = {"pourit_cnn": ("cam_cnn", {"method": "cam"})}
CHANGED = {"pourit_cnn": {"topk_fraction": 0.25}, "pourit_st_cnn": {"body_background": 1.1},
           "pourit_st_round4_cnn": {"body_background": 1.1}}


def test_every_grouped_stage_config_is_the_flat_config_it_replaced():
    assert {p.stem for p in STAGE_CONFIGS.glob("*.json")} >= set(OLD_CONFIGS)
    for name, flat in OLD_CONFIGS.items():
        assert TrainConfig.from_file(STAGE_CONFIGS / f"{name}.json") == \
            TrainConfig.from_dict({**flat, **CHANGED.get(name, {})}), name
    for name, (now, changed) in MOVED.items():
        assert TrainConfig.from_file(STAGE_CONFIGS / f"{now}.json") == \
            TrainConfig.from_dict({**OLD_CONFIGS[name], **changed}), name
    assert DEFAULT_CONFIG == STAGE_CONFIGS / "pourit_b0.json"


def test_every_field_is_in_one_group_and_no_shipped_stage_sets_an_experimental_one():
    listed = [k for keys in GROUPS.values() for k in keys] + list(TOP_LEVEL)
    assert sorted(listed) == sorted(f.name for f in dataclasses.fields(TrainConfig))
    assert {"scale_equivariance", "erase_weight", "ema_decay"} <= set(GROUPS["experimental"])
    for path in STAGE_CONFIGS.glob("*.json"):
        raw = json.loads(path.read_text())
        assert "experimental" not in raw and set(raw) <= {"extends", "description", *TOP_LEVEL, *GROUPS}, path.name


def test_extends_chains_and_merges_group_by_key(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "base.json").write_text(json.dumps({"model": {"backbone": "cnn_s4", "third_stride": 1},
                                                    "optimiser": {"lr_head": 0.001, "batch_size": 4}}))
    (tmp_path / "sub" / "mid.json").write_text(json.dumps({"extends": "../base.json", "method": "cam",
                                                           "optimiser": {"batch_size": 2}}))
    (tmp_path / "sub" / "top.json").write_text(json.dumps({"extends": "mid.json", "schedule": {"seed": 4}}))
    cfg = TrainConfig.from_file(tmp_path / "sub" / "top.json", seed=5)
    assert (cfg.method, cfg.backbone, cfg.third_stride, cfg.lr_head, cfg.batch_size, cfg.seed) == (
        "cam", "cnn_s4", 1, 0.001, 2, 5)  # the parent's lr_head kept beside the child's batch_size; a flag on top
    flat = tmp_path / "flat.json"  # a flat (dumped) file still loads, and a grouped one may extend it
    flat.write_text(json.dumps(dataclasses.asdict(cfg)))
    assert TrainConfig.from_file(flat) == cfg
    (tmp_path / "on_flat.json").write_text(json.dumps({"extends": "flat.json", "schedule": {"iterations": 7}}))
    assert TrainConfig.from_file(tmp_path / "on_flat.json") == dataclasses.replace(cfg, iterations=7)


@pytest.mark.parametrize("raw, key", [
    ({"model": {"backbone": "cnn_s4"}, "optimizer": {"lr_head": 0.1}}, "optimizer"),  # an unknown group
    ({"model": {"lr_head": 0.1}}, "lr_head"),  # a key in the wrong group
    ({"model": {"bakbone": "cnn_s4"}}, "bakbone"),  # an unknown key in a group
    ({"extends": "base.json", "lr_head": 0.1}, "lr_head"),  # a setting outside its group
    ({"model": {"method": "cam"}}, "method"),
    ({"model": ["cnn_s4"]}, "model"),
    ({"extends": "missing.json"}, "missing.json"),
])
def test_a_bad_grouped_config_is_one_line_naming_the_file_and_the_key(tmp_path, raw, key):
    (tmp_path / "base.json").write_text(json.dumps({"model": {"backbone": "cnn_s4"}}))
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=f"{re.escape(str(path))}.*{key}") as info:
        TrainConfig.from_file(path)
    assert "\n" not in str(info.value)


def test_an_extends_cycle_is_named(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps({"extends": "b.json", "method": "cam"}))
    (tmp_path / "b.json").write_text(json.dumps({"extends": "a.json"}))
    with pytest.raises(ValueError, match=r"b\.json.*\"extends\" 'a\.json' makes a cycle \(a\.json -> b\.json -> a"):
        TrainConfig.from_file(tmp_path / "a.json")
    (tmp_path / "self.json").write_text(json.dumps({"extends": "self.json"}))
    with pytest.raises(ValueError, match=r"self\.json.*extends.*cycle"):
        TrainConfig.from_file(tmp_path / "self.json")


def test_every_learned_model_has_a_recipe_whose_last_stage_is_its_method_and_backbone():
    for key in learned_models():
        recipe = load_recipe(recipe_path(key))
        assert recipe.key == key and recipe.shipped_seed == 0 and recipe.description.strip()
        final = plan(recipe, recipe.shipped_seed, runs="runs")[-1]
        assert (final.config.method, final.config.backbone) == (MODELS[key].method, MODELS[key].backbone), key
    pourit = recipe_for("pourit")
    assert [s.name for s in pourit.stages] == ["stage1_warmup", "stage1_warmup_restart", "stage1_pick", "stage1",
                                               "round1", "round2", "round3", "round4", "round5"]
    assert [s.seed_for(2) for s in pourit.stages if not s.pick and not s.init] == [2, 5, 2, 2, 2, 2, 2]
    assert pourit.stage("stage1_pick").pick == ("stage1_warmup", "stage1_warmup_restart")
    assert [pourit.stage(n).stop_at for n in pourit.stage("stage1_pick").pick] == [600, 600]
    branch = pourit.stage("stage1")  # the picked warm-up trains on, with its own seed
    assert branch.init == "stage1_pick" and branch.seed == "picked" and pourit.stage("round1").teacher == "stage1"
    with pytest.raises(ValueError, match="seed of the warm-up its pick chose"):
        branch.seed_for(2)
    warmups = {load_recipe(recipe_path(k)).stages[0] for k in learned_models() if k.endswith("-mitb0")}
    assert len(warmups) == 1 and next(iter(warmups)).stop_at == 1500  # one warm-up, shared by the four


def test_each_shipped_checkpoint_names_its_recipe_and_is_its_last_stage():
    for key in learned_models():
        raw = json.loads(shipped_checkpoint(key).with_suffix(".json").read_text())
        recipe = recipe_for(key)
        assert {k: raw[k] for k in PROVENANCE_KEYS} == {"recipe": key, "recipe_seed": recipe.shipped_seed,
                                                        "recipe_stage": recipe.final.name}
        shipped = TrainConfig.from_dict(raw)
        final = plan(recipe, recipe.shipped_seed, runs="runs")[-1].config
        if shipped.method != "pourit":  # the MiT-B0 rows predate contrast_weight, which only pourit reads
            shipped = dataclasses.replace(shipped, contrast_weight=final.contrast_weight)
        assert shipped == final, key
    assert json.loads(shipped_checkpoint("pourit").with_suffix(".json").read_text())["teacher_checkpoint"] == \
        "runs/pourit_s0/round4/model.pt"
    with pytest.raises(ValueError, match="recipe_seed"):
        TrainConfig.from_dict({"method": "cam", "recipe": "cam", "recipe_seed": "zero"})


def test_reproduce_dry_run_prints_every_stage_and_its_command(tmp_path, capsys):
    assert main(["reproduce", "cam", "--dry-run", "--runs", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for name in ("stage1", "round1", "round2", "round3", "round4"):
        assert f"] {name}: pourit train (to train)" in out
    commands = [line for line in out.splitlines() if line.startswith("pourit train ")]
    assert len(commands) == 5 and "--method cam --seed 0" in commands[0]
    assert f"--teacher {tmp_path}/cam_s0/round3/model.pt" in commands[-1] and "cam_st_round4_cnn.json" in commands[-1]
    assert main(["reproduce", "pourit", "--seed", "1", "--dry-run", "--runs", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "--seed 4 " in out and "STAGE1_PICK=$(pourit pick " in out and "STAGE1_PICK_SEED=$(pourit pick " in out
    assert '--seed "$STAGE1_PICK_SEED" --init "$(dirname "$STAGE1_PICK")/state.pt"' in out
    assert f"--teacher {tmp_path}/pourit_s1/stage1/model.pt" in out
    assert not (tmp_path / "cam_s0").exists()  # nothing run, nothing made


@pytest.mark.parametrize("model, says", [("flow", "'flow' is not trained"), ("nope", "'nope' is not a model"),
                                         ("pourit_st", "renamed: use 'pourit'")])
def test_a_model_with_no_recipe_is_one_line_naming_the_choices(capsys, model, says):
    assert main(["reproduce", model, "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]
    if model != "pourit_st":
        assert "pourit, cam, supervised, pourit-mitb0" in err[0]


def _recipe(tmp_path: Path, stages: list, name: str = "tiny") -> Path:
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({"description": "a test", "shipped_seed": 0, "stages": stages}))
    return path


@pytest.mark.parametrize("stages, field", [
    ([{"name": "a", "config": "c.json", "teachr": "x"}], "teachr"),
    ([{"name": "a", "config": "c.json", "teacher": "b"}, {"name": "b", "config": "c.json"}], "teacher"),
    ([{"name": "a", "config": "c.json", "seed": "S-1"}], "seed"),
    ([{"name": "a", "config": "c.json", "method": "gan"}], "method"),
    ([{"name": "a", "config": "nowhere.json"}], "config"),
    ([{"name": "a", "config": "c.json"}, {"name": "a", "config": "c.json"}], "name"),
    ([{"name": "a", "config": "c.json"}, {"name": "b", "config": "c.json", "init": "a"}], "init"),
    ([{"name": "a", "config": "c.json"}, {"name": "p", "pick": ["a"]},
      {"name": "b", "config": "c.json", "init": "p"}], "init"),  # a pick of stages that are not warm-ups
    ([{"name": "a", "config": "c.json", "stop_at": 1}, {"name": "p", "pick": ["a"]},
      {"name": "b", "config": "c.json", "init": "p", "seed": "S"}], "seed"),  # a branch from a pick has its seed
    ([{"name": "a", "config": "c.json"}, {"name": "p", "pick": ["a"], "seed": "S"}], "seed"),
    ([{"name": "a", "config": "c.json"}, {"name": "p", "pick": ["a", "q"]}], "pick"),
    ([{"name": "a", "config": "c.json"}, {"name": "b", "config": "c.json", "method": "cam"},
      {"name": "p", "pick": ["a", "b"]}], "pick"),
])
def test_a_bad_recipe_is_one_line_naming_the_file_and_the_field(tmp_path, stages, field):
    (tmp_path / "c.json").write_text(json.dumps({"method": "cam"}))
    path = _recipe(tmp_path, stages)
    with pytest.raises(ValueError, match=f"{re.escape(str(path))}.*'{field}'") as info:
        load_recipe(path)
    assert "\n" not in str(info.value)
    path.write_text(json.dumps({"description": "x", "stages": []}))
    with pytest.raises(ValueError, match="shipped_seed"):
        load_recipe(path)


TINY = {"model": {"backbone": "cnn_s4", "third_stride": 1, "image_size": 48, "roi": True},
        "optimiser": {"batch_size": 4},
        "schedule": {"iterations": 2, "warmup_iterations": 1, "lr_warmup_iterations": 1, "eval_every": 2,
                     "eval_images": 4, "threads": 1}}


def test_a_branch_from_a_picked_warm_up_trains_on_with_the_picked_seed(small_dataset, tmp_path, capsys):
    (tmp_path / "stages").mkdir()
    tiny = {**TINY, "method": "cam", "selection": {"select": "best_validation"}}  # a pick reads validation scores
    (tmp_path / "stages" / "tiny.json").write_text(json.dumps(tiny))
    recipe = load_recipe(_recipe(tmp_path, [
        {"name": "warmup", "config": "stages/tiny.json", "seed": "S", "stop_at": 1},
        {"name": "warmup_restart", "config": "stages/tiny.json", "seed": "S+3", "stop_at": 1},
        {"name": "pick", "pick": ["warmup", "warmup_restart"]},
        {"name": "stage1", "config": "stages/tiny.json", "init": "pick"}]))
    runs, lines = tmp_path / "runs", []
    model = reproduce(recipe, 1, small_dataset, runs, progress=False, say=lines.append)
    root = runs / "tiny_s1"
    from perception.training.picking import pick_run

    best, _ = pick_run([root / "warmup", root / "warmup_restart"])
    assert lines[2].startswith("[3/4] pick: picked ") and str(best.model) in lines[2]
    assert f"--seed {best.seed} --init {best.run}/state.pt" in lines[3]
    branch = root / "stage1"
    assert json.loads((branch / "config.json").read_text())["seed"] == best.seed
    assert json.loads((branch / RECORD_FILE).read_text())["inputs"]["init"]["path"] == str(best.run / "state.pt")
    warm_log = (best.run / "log.jsonl").read_text().splitlines()
    assert (branch / "log.jsonl").read_text().splitlines()[:len(warm_log)] == warm_log  # it went on from there
    assert model.read_bytes() == (branch / "model.pt").read_bytes()
    assert main(["pick", str(root / "warmup"), str(root / "warmup_restart"), "--seed-only"]) == 0
    assert capsys.readouterr().out.strip() == str(best.seed)
    lines.clear()
    reproduce(recipe, 1, small_dataset, runs, dry_run=True, say=lines.append)
    assert sum("(done: skipped)" in line for line in lines) == 3 and f"--seed {best.seed} --init" in lines[-2]


@pytest.mark.slow  # CI's 15-minute budget: run with --runslow
def test_reproduce_runs_the_stages_then_skips_them_remakes_a_removed_one_and_resumes(small_dataset, tmp_path,
                                                                                      monkeypatch):
    (tmp_path / "stages").mkdir()
    (tmp_path / "stages" / "tiny.json").write_text(json.dumps(TINY))
    (tmp_path / "stages" / "tiny_st.json").write_text(json.dumps({"extends": "tiny.json", "method": "cam_st"}))
    recipe = load_recipe(_recipe(tmp_path, [
        {"name": "stage1", "config": "stages/tiny.json", "method": "cam", "seed": "S"},
        {"name": "round1", "config": "stages/tiny_st.json", "seed": "S", "teacher": "stage1"}]))
    runs, lines = tmp_path / "runs", []

    def run(**kw) -> Path:
        lines.clear()
        return reproduce(recipe, 0, small_dataset, runs, progress=False, say=lines.append, **kw)

    model = run()
    root = runs / "tiny_s0"
    assert model == root / "model.pt" and [line.split(":")[0] for line in lines[:2]] == ["[1/2] stage1",
                                                                                          "[2/2] round1"]
    assert "training: pourit train --config" in lines[1] and f"cp {root}/model.pt" in lines[-1]
    shipped = json.loads((root / "model.json").read_text())
    assert (shipped["recipe"], shipped["recipe_seed"], shipped["recipe_stage"]) == ("tiny", 0, "round1")
    assert shipped["teacher_checkpoint"] == str(root / "stage1" / "model.pt")
    assert model.read_bytes() == (root / "round1" / "model.pt").read_bytes()
    assert json.loads((root / "round1" / RECORD_FILE).read_text())["inputs"]["teacher"]["path"] == \
        str(root / "stage1" / "model.pt")
    from perception.segmenter import LearnedSegmenter

    assert LearnedSegmenter(model).sigma > 0  # model.json beside it, as a shipped checkpoint's
    made = {s: (root / s / "model.pt").stat().st_mtime_ns for s in ("stage1", "round1")}
    weights = (root / "round1" / "model.pt").read_bytes()

    reproduce(recipe, 0, small_dataset, runs, dry_run=True, say=lines.append)
    assert sum("(done: skipped)" in line for line in lines) == 2
    run()  # again: nothing to do
    assert [line.split(": ", 1)[1].split(" (")[0] for line in lines[:2]] == ["done, skipped"] * 2
    assert {s: (root / s / "model.pt").stat().st_mtime_ns for s in made} == made

    (root / "round1" / "model.pt").unlink()  # a stage that lost its model is trained again, the one before kept
    run()
    assert "done, skipped" in lines[0] and "training again" in lines[1]
    assert (root / "stage1" / "model.pt").stat().st_mtime_ns == made["stage1"]
    assert (root / "round1" / "model.pt").read_bytes() == weights  # deterministic: the same weights

    (root / "round1" / "model.pt").unlink()  # interrupted after a saved state: the next run resumes it
    interrupt_training_at(monkeypatch, CamSelfTraining, 1, "hard")
    with pytest.raises(TrainingInterrupted, match="stage round1: .*iteration 1.*pourit reproduce again"):
        run(save_every=1)
    assert (root / "round1" / RESUME_FILE).is_file()
    monkeypatch.undo()
    run()
    assert "resuming" in lines[1] and not (root / "round1" / RESUME_FILE).exists()
    assert (root / "round1" / "model.pt").read_bytes() == weights

    (tmp_path / "stages" / "tiny_st.json").write_text(json.dumps({"extends": "tiny.json", "method": "cam_st",
                                                                  "optimiser": {"lr_head": 0.001}}))
    recipe = load_recipe(recipe.path)  # a stage whose folder holds a run of other settings is refused, not replaced
    with pytest.raises(ValueError, match=r"stage round1: .*round1.*other settings \(lr_head 0.004 saved, 0.001 "
                                         r"now\).*--overwrite"):
        run()
    assert (root / "round1" / "model.pt").read_bytes() == weights
