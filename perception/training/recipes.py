"""Recipes: every stage that makes a shipped model, and ``pourit reproduce MODEL`` that runs them in order.

A recipe (``perception/recipes/KEY.json``, one per learned model of :data:`perception.registry.MODELS`) is
declarative: a line saying what it makes, the seed that ships, and its stages in order::

    {"description": "...", "shipped_seed": 0,
     "stages": [
       {"name": "stage1",         "config": "stages/pourit_cnn.json", "seed": "S"},
       {"name": "stage1_restart", "config": "stages/pourit_cnn.json", "seed": "S+3"},
       {"name": "stage1_pick",    "pick": ["stage1", "stage1_restart"]},
       {"name": "round1",         "config": "stages/pourit_st_cnn.json", "seed": "S", "teacher": "stage1_pick"},
       ...]}

A training stage is one ``pourit train`` run: its stage ``config`` (relative to the recipe; grouped, see
:mod:`perception.training.config`), the ``seed`` rule (``"S"``, the seed reproduced, or ``"S+N"``), and, as
``pourit train``'s flags, an optional ``method`` and ``threads``, a ``teacher`` (an earlier stage whose model.pt
teaches it), ``stop_at`` (a warm-up) and ``init`` (an earlier ``stop_at`` stage it branches from, or a pick among
such stages). A stage with ``shared`` is the same run in every recipe that names it (the MiT-B0 warm-up), trained
once. A ``pick`` stage trains nothing: it is the earlier stage, among those it lists (seeds of one config), with the
best validation mIoU (:mod:`perception.training.picking`). A stage branching from a pick has no ``seed`` rule: it
continues the picked warm-up, so it trains with that warm-up's seed (a branch continues its warm-up's schedule and
draws) — PourIt!'s stage-1 restarts are picked this way after their first 600 iterations, so that only the picked
seed trains to the end. The last stage is the model.

:func:`reproduce` runs the stages into ``RUNS/KEY_sS/STAGE/`` (a shared stage: ``RUNS/shared/NAME_sS/``), each a
normal ``pourit train`` run folder, then copies the last one's ``model.pt`` and config to ``RUNS/KEY_sS/model.pt``
and ``model.json`` (the config naming its recipe, as a shipped checkpoint's does). It resumes: a stage whose folder
holds its finished run (the whole log, no ``resume.pt``, the config it would train) is skipped, an interrupted one
(``resume.pt``) continues as ``pourit train --resume`` does, a folder left without a model or state is trained
again. A finished stage whose teacher or warm-up was trained again since (``reproduce.json`` in its folder records
their SHA-256) is trained again too. A folder holding a run of other settings is refused unless ``overwrite``
(which trains every stage again).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import shlex
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from perception.io.json_files import read_json_file
from perception.io.output_files import atomic_output, write_text_atomic
from perception.registry import METHODS
from perception.training.config import TrainConfig, read_config_file

__all__ = ["Recipe", "Stage", "StagePlan", "load_recipe", "recipe_for", "recipe_choices", "plan", "reproduce",
           "RECORD_FILE", "DEFAULT_DATA"]

RECORD_FILE = "reproduce.json"  # in a stage's run folder: which recipe stage made it, from which input files
DEFAULT_DATA = Path("data/pourit_sim")
RECIPE_KEYS = ("description", "shipped_seed", "stages")
STAGE_KEYS = ("name", "config", "seed", "method", "threads", "teacher", "stop_at", "init", "shared", "pick")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_SEED = re.compile(r"^S(?:\+(\d+))?$")
PICKED = "picked"  # the seed rule of a stage branching from a pick: the picked warm-up's seed


@dataclass(frozen=True)
class Stage:
    """One stage as the recipe writes it."""

    name: str
    config: Path | None = None  # a training stage's stage config (resolved against the recipe's folder)
    seed: str = "S"
    method: str | None = None
    threads: int | None = None
    teacher: str | None = None
    stop_at: int | None = None
    init: str | None = None
    shared: str | None = None
    pick: tuple[str, ...] = ()

    def seed_for(self, seed: int) -> int:
        if self.seed == PICKED:
            raise ValueError(f"stage {self.name!r} trains with the seed of the warm-up its pick chose: it is known "
                             "once that pick is made")
        offset = _SEED.match(self.seed).group(1)
        return seed + int(offset or 0)


@dataclass(frozen=True)
class Recipe:
    key: str  # the model it makes (the file's name)
    path: Path
    description: str
    shipped_seed: int
    stages: tuple[Stage, ...]

    def stage(self, name: str) -> Stage:
        return next(s for s in self.stages if s.name == name)

    @property
    def final(self) -> Stage:
        return self.stages[-1]

    def trained_by(self, name: str) -> Stage:
        """The training stage behind ``name``: itself, or a pick's first candidate (all share one config)."""
        stage = self.stage(name)
        while stage.pick:
            stage = self.stage(stage.pick[0])
        return stage


@dataclass
class StagePlan:
    """One stage for one seed: where it runs, what it trains (or picks between) and the command it amounts to."""

    stage: Stage
    out: Path | None  # a training stage's run folder
    config: TrainConfig | None = None
    teacher: Path | str | None = None
    init: Path | None = None
    candidates: tuple[Path, ...] = ()  # a pick: the run folders it picks between
    command: str = ""
    status: str = ""  # "new", "done", "interrupted", "redo" (to train again), "other" (a run of other settings)
    why: str = ""
    model: Path | None = None  # what it gives the next stages: its model.pt (a pick: the picked one's)
    seed: int | None = None  # the seed it trains with (a pick: the picked run's, once made)
    inputs: dict[str, Path] = field(default_factory=dict)


# -- reading -------------------------------------------------------------------------------------------------------

def _fail(where: str, message: str) -> ValueError:
    return ValueError(f"{where}: {message}")


def _is_int(v: Any, low: int) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= low


def load_recipe(path: str | Path) -> Recipe:
    """A recipe file, checked: errors are one line naming the file and the field."""
    path = Path(path)
    raw = read_json_file(path, "recipe")
    where = f"recipe {str(path)!r}"
    if not isinstance(raw, dict):
        raise _fail(where, f"must hold a JSON object, got {type(raw).__name__}")
    unknown = sorted(set(raw) - set(RECIPE_KEYS))
    if unknown:
        raise _fail(where, f"unknown field {unknown[0]!r}; expected {', '.join(RECIPE_KEYS)}")
    for key in RECIPE_KEYS:
        if key not in raw:
            raise _fail(where, f"field {key!r} is missing")
    if not (isinstance(raw["description"], str) and raw["description"].strip()):
        raise _fail(where, f"field 'description' must be a one-line string, got {raw['description']!r}")
    if not _is_int(raw["shipped_seed"], 0):
        raise _fail(where, f"field 'shipped_seed' must be an integer >= 0, got {raw['shipped_seed']!r}")
    if not (isinstance(raw["stages"], list) and raw["stages"]):
        raise _fail(where, "field 'stages' must be a non-empty list of stages")
    stages: list[Stage] = []
    for i, item in enumerate(raw["stages"]):
        stages.append(_stage(item, f"{where}: stages[{i}]", path.parent, stages))
    return Recipe(path.stem, path, raw["description"], raw["shipped_seed"], tuple(stages))


def _stage(raw: Any, where: str, folder: Path, before: list[Stage]) -> Stage:
    if not isinstance(raw, dict):
        raise _fail(where, f"must be a JSON object, got {type(raw).__name__}")
    name = raw.get("name")
    if not (isinstance(name, str) and _NAME.match(name)):
        raise _fail(where, f"field 'name' must be a name of letters, digits, '_', '-' or '.', got {name!r}")
    where = f"{where} ({name!r})"
    unknown = sorted(set(raw) - set(STAGE_KEYS))
    if unknown:
        raise _fail(where, f"unknown field {unknown[0]!r}; expected {', '.join(STAGE_KEYS)}")
    earlier = {s.name: s for s in before}
    if name in earlier:
        raise _fail(where, f"field 'name': a stage {name!r} comes earlier")

    def earlier_stage(key: str) -> str:
        ref = raw[key]
        if ref not in earlier:
            raise _fail(where, f"field {key!r} names {ref!r}, which is not an earlier stage "
                        f"({', '.join(earlier) or 'none'})")
        return ref

    if "pick" in raw:
        extra = sorted(set(raw) - {"name", "pick"})
        if extra:
            raise _fail(where, f"field {extra[0]!r}: a pick stage has only a name and the stages it picks from")
        if not (isinstance(raw["pick"], list) and raw["pick"] and all(isinstance(r, str) for r in raw["pick"])):
            raise _fail(where, f"field 'pick' must list the earlier stages to pick from, got {raw['pick']!r}")
        picks = list(raw["pick"])
        for ref in picks:
            if ref not in earlier or earlier[ref].pick:
                raise _fail(where, f"field 'pick' names {ref!r}, which is not an earlier training stage")
        settings = {dataclasses.replace(earlier[ref], name="", seed="S") for ref in picks}
        if len(settings) > 1:
            raise _fail(where, "field 'pick': the stages it picks from must share one config (seeds of one recipe)")
        return Stage(name=name, pick=tuple(picks))
    if "config" not in raw:
        raise _fail(where, "field 'config' is missing (a training stage names its stage config; a pick lists 'pick')")
    if not (isinstance(raw["config"], str) and raw["config"].strip()):
        raise _fail(where, f"field 'config' must be a path relative to the recipe, got {raw['config']!r}")
    config = folder / raw["config"]
    try:
        read_config_file(config)  # its errors now, naming the recipe (the config is built when the stage is planned)
    except ValueError as exc:
        raise _fail(where, f"field 'config': {exc}") from None
    init = earlier_stage("init") if "init" in raw else None
    init_pick = init is not None and bool(earlier[init].pick)
    seed = raw.get("seed", PICKED if init_pick else "S")
    if init_pick and "seed" in raw:
        raise _fail(where, f"field 'seed': a stage branching from the pick {init!r} trains with the seed of the "
                    "warm-up it picks, so it has no seed rule")
    if not init_pick and not (isinstance(seed, str) and _SEED.match(seed)):
        raise _fail(where, f"field 'seed' must be 'S' or 'S+N' (S: the seed reproduced), got {seed!r}")
    method = raw.get("method")
    if method is not None and method not in METHODS:
        raise _fail(where, f"field 'method' {method!r} is not a training method ({', '.join(METHODS)})")
    for key in ("threads", "stop_at"):
        if key in raw and not _is_int(raw[key], 1):
            raise _fail(where, f"field {key!r} must be an integer >= 1, got {raw[key]!r}")
    shared = raw.get("shared")
    if shared is not None and not (isinstance(shared, str) and _NAME.match(shared)):
        raise _fail(where, f"field 'shared' must be a name, got {shared!r}")
    teacher = earlier_stage("teacher") if "teacher" in raw else None
    if init is not None:
        warmups = [earlier[n] for n in earlier[init].pick] if init_pick else [earlier[init]]
        if any(w.stop_at is None for w in warmups):
            what = f"the pick {init!r} of stages without" if init_pick else f"{init!r}, which has no"
            raise _fail(where, f"field 'init' names {what} 'stop_at': only a warm-up is branched from")
    return Stage(name=name, config=config, seed=seed, method=method, threads=raw.get("threads"), teacher=teacher,
                 stop_at=raw.get("stop_at"), init=init, shared=shared)


def recipe_choices() -> tuple[str, ...]:
    """The models that have a recipe: the learned models of the registry with ``perception/recipes/KEY.json``."""
    from perception.registry import learned_models, recipe_path

    return tuple(k for k in learned_models() if recipe_path(k).is_file())


def recipe_for(name: str) -> Recipe:
    """The recipe of model ``name``; one line naming the choices for a model that has none."""
    from perception.registry import MODELS, RENAMED, recipe_path

    choices = recipe_choices()
    if name in choices:
        return load_recipe(recipe_path(name))
    if name in RENAMED:
        raise ValueError(f"model {name!r} was renamed: use {RENAMED[name]!r}")
    why = ("is not trained: it has no recipe" if name in MODELS and not MODELS[name].learned else
           f"has no recipe ({str(recipe_path(name))!r} is missing)" if name in MODELS else "is not a model")
    raise ValueError(f"{name!r} {why}; the models with a recipe: {', '.join(choices)}")


# -- planning ------------------------------------------------------------------------------------------------------

def run_root(recipe: Recipe, seed: int, runs: str | Path) -> Path:
    """``RUNS/KEY_sS``: where a seed's stages, and the model they make, go."""
    return Path(runs) / f"{recipe.key}_s{seed}"


def stage_folder(recipe: Recipe, stage: Stage, seed: int, runs: str | Path) -> Path:
    if stage.shared is not None:
        return Path(runs) / "shared" / f"{stage.shared}_s{seed}"
    return run_root(recipe, seed, runs) / stage.name


def _shown(path: Path | str) -> str:
    """A path as a command line shows it: relative to here when it is under here."""
    p = Path(path)
    if p.is_absolute():
        try:
            p = p.relative_to(Path.cwd())
        except ValueError:
            pass
    return shlex.quote(str(p))


def _variable(stage: Stage) -> str:
    return re.sub(r"[^A-Za-z0-9]", "_", stage.name).upper()


def plan(recipe: Recipe, seed: int, runs: str | Path = "runs", data: str | Path | None = None) -> list[StagePlan]:
    """Every stage for seed ``seed``: its folder, its config, its command and what its folder holds now.

    A pick whose candidates have not all finished is unknown yet: the stages after it name it by the shell variable
    its command sets, and count as not trained.
    """
    plans: list[StagePlan] = []
    by_name: dict[str, StagePlan] = {}
    for stage in recipe.stages:
        p = _plan_stage(recipe, stage, seed, runs, data, by_name)
        plans.append(p)
        by_name[stage.name] = p
    return plans


def _plan_stage(recipe: Recipe, stage: Stage, seed: int, runs, data, by_name: dict[str, StagePlan]) -> StagePlan:
    if stage.pick:
        cands = tuple(by_name[n].out for n in stage.pick)
        p = StagePlan(stage, None, candidates=cands)
        p.command = (f"{_variable(stage)}=$(pourit pick {' '.join(_shown(c) for c in cands)} --path-only)")
        if any(s.init == stage.name for s in recipe.stages):  # a branch needs the picked warm-up's seed too
            p.command += f"; {_variable(stage)}_SEED=$(pourit pick {' '.join(_shown(c) for c in cands)} --seed-only)"
        if all(by_name[n].status == "done" for n in stage.pick):
            from perception.training.picking import pick_run

            best, _ = pick_run(list(cands))
            p.model, p.seed, p.status = best.model, best.seed, "done"
        else:
            p.status = "new"
        return p
    out = stage_folder(recipe, stage, seed, runs)
    p = StagePlan(stage, out, model=out / "model.pt")
    teacher_flag = None
    if stage.teacher is not None:
        up = by_name[stage.teacher]
        if up.model is not None:
            p.teacher = p.inputs["teacher"] = up.model
            teacher_flag = _shown(up.model)
        else:  # a pick not made yet: its command sets a shell variable
            p.teacher = f"${_variable(up.stage)}"
            teacher_flag = f'"{p.teacher}"'
    init_flag = seed_flag = None
    p.seed = None if stage.seed == PICKED else stage.seed_for(seed)
    if stage.init is not None:
        up = by_name[stage.init]
        if up.stage.pick:  # branch from the picked warm-up, with its seed
            p.seed = up.seed
            if up.model is not None:
                p.init = p.inputs["init"] = up.model.parent / "state.pt"
            else:  # not picked yet: the pick's command sets both shell variables
                var = _variable(up.stage)
                init_flag, seed_flag = f'"$(dirname "${var}")/state.pt"', f'"${var}_SEED"'
        else:
            p.init = p.inputs["init"] = up.out / "state.pt"
    if p.seed is not None:
        p.config = TrainConfig.from_file(stage.config, method=stage.method, seed=p.seed, threads=stage.threads,
                                         teacher_checkpoint=str(p.teacher) if p.teacher is not None else None)
    flags = [("--config", _shown(stage.config)), ("--method", stage.method), ("--seed", seed_flag or p.seed),
             ("--threads", stage.threads), ("--teacher", teacher_flag), ("--stop-at", stage.stop_at),
             ("--init", init_flag or (_shown(p.init) if p.init is not None else None)),
             ("--data", _shown(data if data is not None else DEFAULT_DATA)), ("--out", _shown(out))]
    p.command = "pourit train " + " ".join(f"{k} {v}" for k, v in flags if v is not None)
    if p.seed is None:  # a branch whose pick is not made yet: nothing its folder can be checked against
        p.status = "new"
        return p
    upstream_pending = any(by_name[n].status != "done" for n in (stage.teacher, stage.init) if n)
    p.status, p.why = ("new", "") if upstream_pending and not (out / "resume.pt").exists() else _status(p)
    return p


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _inputs_record(p: StagePlan) -> dict:
    return {k: {"path": str(v), "sha256": _sha256(Path(v))} for k, v in sorted(p.inputs.items())}


def _finished_log(out: Path, end: int) -> bool:
    """The run's log reaches its last iteration (evaluated): the run ended, not a kill between two saves."""
    try:
        lines = (out / "log.jsonl").read_text().splitlines()
        last = json.loads(lines[-1]) if lines else {}
    except (OSError, ValueError):
        return False
    return last.get("step") == end - 1 and "val_mIoU" in last


def _status(p: StagePlan) -> tuple[str, str]:
    """What the stage's folder holds, against what the stage would train (``status``, and why in words)."""
    from perception.training.state import RESUME_FILE, RUN_FILES, config_differences

    out = p.out
    if not out.is_dir() or not any((out / f).exists() for f in RUN_FILES):
        return "new", ""
    if (out / RESUME_FILE).exists():
        return "interrupted", f"resumes from {RESUME_FILE}"
    end = p.stage.stop_at or p.config.iterations
    if not ((out / "model.pt").is_file() and (out / "config.json").is_file() and _finished_log(out, end)
            and (p.stage.stop_at is None or (out / "state.pt").is_file())):
        return "redo", "its run did not finish and left nothing to resume"
    try:
        saved = json.loads((out / "config.json").read_text())
        diffs = config_differences(saved, p.config)
    except (OSError, ValueError):
        return "redo", "its config.json is unreadable"
    record = None
    if (out / RECORD_FILE).is_file():
        try:
            record = json.loads((out / RECORD_FILE).read_text())
        except ValueError:
            record = None
    if diffs:
        if record is not None and all(d.startswith("teacher_checkpoint ") for d in diffs):
            return "redo", "the stage it learns from is another run now"
        return "other", "; ".join(diffs)
    if record is not None and set(p.inputs):
        try:
            if record.get("inputs") != _inputs_record(p):
                return "redo", "its " + " and ".join(p.inputs) + " changed since it was trained"
        except OSError:
            pass
    return "done", ""


# -- running -------------------------------------------------------------------------------------------------------

def reproduce(recipe: Recipe, seed: int | None = None, data: str | Path | None = None, runs: str | Path = "runs", *,
              dry_run: bool = False, overwrite: bool = False, save_every: int | None = None, progress: bool = True,
              say: Callable[[str], None] = print) -> Path | None:
    """Run ``recipe``'s stages for ``seed`` (default: the one that ships) in order, resuming; returns the model's
    ``RUNS/KEY_sS/model.pt`` (``dry_run``: prints every stage's command and returns None)."""
    seed = recipe.shipped_seed if seed is None else seed
    root = run_root(recipe, seed, runs)
    n = len(recipe.stages)
    if dry_run:
        plans = plan(recipe, seed, runs, data)
        say(f"# {recipe.key} seed {seed} ({_shown(recipe.path)}): {recipe.description}")
        for i, p in enumerate(plans, 1):
            state = {"new": "to train", "done": "done: skipped", "interrupted": "interrupted: resumes",
                     "redo": f"to train again: {p.why}", "other": f"holds another run: {p.why}"}[p.status]
            if overwrite and p.out is not None:
                state = "to train again (--overwrite)"
            if p.stage.pick:
                state = f"picks {_shown(p.model)}" if p.model is not None else "picks once they are trained"
            say(f"# [{i}/{n}] {p.stage.name}: {'pourit pick' if p.stage.pick else 'pourit train'} ({state})")
            say(p.command)
        final = _shown(plans[-1].model) if plans[-1].model is not None else f'"${_variable(plans[-1].stage)}"'
        say(f"# then: {final} and its config to {_shown(root / 'model.pt')} + {_shown(root / 'model.json')}")
        return None
    from perception.training.loop import train
    from perception.training.state import TrainingInterrupted, resume_settings

    by_name: dict[str, StagePlan] = {}
    for i, stage in enumerate(recipe.stages, 1):
        p = _plan_stage(recipe, stage, seed, runs, data, by_name)
        by_name[stage.name] = p
        head = f"[{i}/{n}] {stage.name}"
        if stage.pick:
            from perception.training.picking import pick_run

            best, scores = pick_run(list(p.candidates))
            p.model, p.seed, p.status = best.model, best.seed, "done"
            shown = ", ".join(f"{_shown(s.run)} {s.val_miou:.1f}" for s in scores)
            say(f"{head}: picked {_shown(best.model)} (validation mIoU: {shown})")
            continue
        if p.status == "done" and not overwrite:
            say(f"{head}: done, skipped ({_shown(p.out)})")
            continue
        if p.status == "other" and not overwrite:
            raise ValueError(f"stage {stage.name}: {str(p.out)!r} holds a run of other settings ({p.why}): "
                             "remove it to train this stage again, or pass --overwrite to train every stage again")
        resume = p.status == "interrupted" and not overwrite
        kw: dict[str, Any] = {"save_every": save_every}
        run_data = data if data is not None else DEFAULT_DATA
        if resume:
            _, saved_run = resume_settings(p.out)
            run_data = data if data is not None else saved_run.get("data", DEFAULT_DATA)
            kw["save_every"] = save_every if save_every is not None else saved_run.get("save_every")
        verb = "resuming" if resume else "training again" if p.status != "new" else "training"
        why = f" ({p.why})" if p.why and p.status == "redo" and not overwrite else ""
        say(f"{head}: {verb}{why}: {p.command}")
        try:
            train(p.config, run_data, p.out, progress=progress, stop_at=stage.stop_at, init=p.init, resume=resume,
                  overwrite=not resume and (overwrite or p.status != "new"), **kw)
        except TrainingInterrupted as exc:
            raise TrainingInterrupted(f"stage {stage.name}: {exc}; or run this pourit reproduce again, which "
                                      "resumes it") from None
        except ValueError as exc:
            raise ValueError(f"stage {stage.name}: {exc}") from None
        write_text_atomic(p.out / RECORD_FILE, json.dumps({"recipe": recipe.key, "seed": seed, "stage": stage.name,
                                                           "inputs": _inputs_record(p)}, indent=2) + "\n")
        p.status = "done"
    return _finish(recipe, seed, root, by_name[recipe.final.name], say)


def _finish(recipe: Recipe, seed: int, root: Path, last: StagePlan, say: Callable[[str], None]) -> Path:
    """The last stage's model and config (naming the recipe) as ``ROOT/model.pt`` + ``model.json``."""
    from perception.registry import shipped_checkpoint

    model = Path(last.model)
    config = json.loads((model.parent / "config.json").read_text())
    config.update(recipe=recipe.key, recipe_seed=seed, recipe_stage=recipe.final.name)
    with atomic_output(root / "model.pt") as tmp:
        shutil.copyfile(model, tmp)
    write_text_atomic(root / "model.json", json.dumps(config, indent=2) + "\n")
    ship = shipped_checkpoint(recipe.key)
    say(f"{recipe.key} seed {seed}: {_shown(root / 'model.pt')} (stage {recipe.final.name}, "
        f"{_shown(model)}; its config {_shown(root / 'model.json')})")
    say(f"ship it: cp {_shown(root / 'model.pt')} {_shown(ship)} && cp {_shown(root / 'model.json')} "
        f"{_shown(ship.with_suffix('.json'))}")
    return root / "model.pt"

