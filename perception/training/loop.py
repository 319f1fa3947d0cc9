"""Train a learned perception method on the sim dataset (paper Sec. 3.2–3.4): PourIt! and its baselines.

    pourit train --method pourit --data data/pourit_sim --out runs/pourit
    pourit train --method cam    --data data/pourit_sim --out runs/cam      # plain CAM, no contrast
    pourit train --method pourit --no-pos ...                                # Tab. 4 ablations
    pourit train --method afa    ...     # AFA-style baseline (perception/cam/refinement.py)
    pourit train --method supervised ... # fully supervised upper bound: reads the train masks
    pourit train --resume runs/pourit    # continue an interrupted run from its last saved state

    # the CNN recipe stage by stage (`pourit reproduce pourit` runs them all; the stage configs name their method,
    # --method overrides it): stage 1, then stage 2 on the frozen stage-1 CAM that --teacher (or the config's
    # teacher_checkpoint) names
    C=perception/recipes/stages
    pourit train --config $C/pourit_cnn.json --seed 0 --stop-at 600 --out runs/pourit_w0   # a warm-up
    pourit train --config $C/pourit_cnn.json --seed 3 --stop-at 600 --out runs/pourit_w3   # its restart
    pourit pick runs/pourit_w0 runs/pourit_w3            # the better on validation trains on (say seed 3):
    pourit train --config $C/pourit_cnn.json --seed 3 --init runs/pourit_w3/state.pt --out runs/pourit_cnn_s0
    pourit train --config $C/cam_cnn.json --out runs/cam_cnn
    pourit train --config $C/pourit_st_cnn.json --teacher runs/pourit_cnn_s0/model.pt --out runs/pst
    pourit train --config $C/cam_st_cnn.json --teacher runs/cam_cnn/model.pt --out runs/cam_st_cnn
    pourit train --config $C/supervised_cnn.json --out runs/supervised_cnn

The loop is generic: the config's method (a :class:`~perception.methods.base.LearnedMethod`
named in :mod:`perception.registry`) says which model it trains, its losses for a
batch, its score map and whether it reads the train masks; nothing here knows a
method by name. One recipe for every method (same config, same budget): AdamW with a
10× faster head, linear learning-rate warm-up then poly decay, cls-only warm-up
before the contrast terms start (AFA's affinity and segmentation terms start at the
same iteration). The weakly supervised methods read only ``LiquidClassificationDataset``
(images + labels, never a mask); only a method with ``reads_train_masks`` (``supervised``)
reads the train masks. Every ``eval_every`` iterations the mIoU on a fixed subset of the
dataset's ``validation`` split is logged (``val_split``), or — a dataset made before that split
existed — of ``test_seen``, for monitoring only; never used for the loss. ``select`` says which
weights ``model.pt`` holds: the last (default) or the best on validation
(:mod:`perception.training.selection`), of the trained weights or, with ``ema_decay``, of their moving
average (:mod:`perception.training.weight_average`). Deterministic given the seed on one machine
(fixed thread count, single-process loading, seeded generators) — and across an interruption:
every ``save_every`` iterations (and on Ctrl-C) the run writes a resumable state
(:mod:`perception.training.state`), and ``resume=True`` continues it to the same log and
byte-identical weights. A folder that already holds a run is refused unless ``overwrite``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset

from perception.data.colour import ColourJitter
from perception.data.datasets import Augment, DrawRequest, LiquidClassificationDataset, LiquidSegmentationDataset
from perception.data.format import IGNORE_INDEX
from perception.geometry.roi import Box, paste_roi
from perception.methods.base import LearnedMethod
from perception.methods.loader import make_method
from perception.metrics import ConfusionMeter
from perception.training.config import ARCH_KEYS, TrainConfig
from perception.training.prefetch import PrefetchedEpoch
from perception.training.selection import CheckpointSelector, evaluation_split
from perception.training.state import (
    DEFAULT_SAVE_EVERY,
    RESUME_FILE,
    TrainingInterrupted,
    atomic_save,
    atomic_write_text,
    capture_rng,
    check_run_folder,
    clear_run,
    config_differences,
    deferred_sigint,
    load_resume_state,
    load_state_file,
    restore_rng,
)
from perception.training.weight_average import WeightAverage

__all__ = ["TrainConfig", "PairedBatchSampler", "learning_rate_factor", "load_branch_state", "evaluate_score_maps",
           "train"]


class PairedBatchSampler(torch.utils.data.Sampler):
    """Batches of (positive, its empty-source partner) pairs, shuffled by a seeded generator.

    The collector keeps every positive with its negative twin (same trajectory and
    scene, no liquid). Putting both in one batch makes the only difference the
    classifier can use the liquid itself — the signal the paper's data pipeline is
    built to isolate — which is what lets a from-scratch model learn it on a CPU
    budget. Balanced by construction.

    With ``shared_draws`` it yields :class:`~perception.data.datasets.DrawRequest` items: both twins
    of a pair get one augmentation seed (drawn per pair and epoch with the order) and the
    positive's ROI, so that they still differ only by the liquid after augmentation.

    A hard-negative pair (a dry frame of the full run and its empty twin, both label 0) is a pair
    like the others, anchored by its first record in the manifest: its twins differ only by the
    containers' contents, which so cannot be the cue.
    """

    def __init__(self, records: list[dict], batch_size: int, generator: torch.Generator,
                 shared_draws: bool = False) -> None:
        if batch_size < 2 or batch_size % 2:
            raise ValueError(f"paired batches need an even batch_size >= 2, got {batch_size}")
        index = {r["file"]: i for i, r in enumerate(records)}
        self.pairs = []
        for i, r in enumerate(records):
            if r["label"] == 1 or r.get("hard_negative"):
                j = index.get(r.get("pair"))
                if j is None:
                    what = "positive" if r["label"] == 1 else "hard negative"
                    raise ValueError(f"{what} {r['file']!r} has no partner in the manifest (pair={r.get('pair')!r})")
                if r["label"] == 1 or j > i:
                    self.pairs.append((i, j))
        self.batch_size = batch_size
        self.generator = generator
        self.shared_draws = shared_draws

    def __iter__(self):
        order = torch.randperm(len(self.pairs), generator=self.generator).tolist()
        seeds = None
        if self.shared_draws:  # drawn with the order, at the epoch's start: a resume that replays it replays these
            seeds = torch.randint(0, 2**62, (len(self.pairs),), generator=self.generator).tolist()
        per = self.batch_size // 2
        for b in range(len(order) // per):
            chosen = order[b * per : (b + 1) * per]
            if seeds is None:
                yield [k for p in chosen for k in self.pairs[p]]
            else:
                yield [DrawRequest(k, seeds[p], self.pairs[p][0]) for p in chosen for k in self.pairs[p]]

    def __len__(self) -> int:
        return len(self.pairs) // (self.batch_size // 2)


def learning_rate_factor(step: int, cfg: TrainConfig, start: int = 0) -> float:
    """Linear warm-up (from ``start``, where a branch's fresh optimiser begins), then poly decay to zero."""
    poly = (1.0 - step / cfg.iterations) ** cfg.poly_power
    if step - start < cfg.lr_warmup_iterations:
        return poly * (step - start + 1) / cfg.lr_warmup_iterations
    return poly


def load_branch_state(path: str | Path, cfg: TrainConfig, model: torch.nn.Module) -> dict:
    """Load a shared warm-up (``pourit train --stop-at N``) into ``model``; returns the saved state.

    The warm-up must come from the same architecture, input, budget and seed (a branch
    continues its schedule). The encoder and classifier load strictly; the heads a model adds
    to the classifier (its ``extra_heads``: a dense model's decoder and affinity head) are
    the only parameters allowed to be new.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"warm-up state {str(path)!r} not found (make it with `pourit train --stop-at N`)")
    state = load_state_file(path, "warm-up state")  # weights_only: a foreign pickle is refused unread
    if not isinstance(state, dict) or not {"model", "step", "config"} <= set(state):
        raise ValueError(f"{str(path)!r} is not a warm-up state written by `pourit train --stop-at`")
    bad = {k: (state["config"].get(k), getattr(cfg, k)) for k in ARCH_KEYS if state["config"].get(k) != getattr(cfg, k)}
    if bad:
        raise ValueError(f"warm-up state {str(path)!r} does not match this config: " +
                         ", ".join(f"{k} {a!r} there vs {b!r} here" for k, (a, b) in bad.items()))
    if state["step"] > cfg.warmup_iterations:
        raise ValueError(f"warm-up state {str(path)!r} is at step {state['step']}, past the cls-only warm-up "
                         f"({cfg.warmup_iterations}): it is not a shared starting point")
    own = model.state_dict()
    missing = set(own) - set(state["model"])
    unexpected = set(state["model"]) - set(own)
    allowed_new = {k for k in missing if k.split(".")[0] in getattr(model, "extra_heads", ())}
    if unexpected or missing - allowed_new:
        raise ValueError(f"warm-up state {str(path)!r} does not fit a {type(model).__name__}: "
                         f"missing {sorted(missing - allowed_new)}, unexpected {sorted(unexpected)}")
    model.load_state_dict({**own, **state["model"]}, strict=True)
    return state


def evaluate_score_maps(method: LearnedMethod, model: torch.nn.Module, dataset, batch_size: int = 8) -> dict:
    """mIoU (docs/evaluation.md) of the method's (prediction-gated) score maps over ``dataset``, on the full frame."""
    model.eval()
    meter = ConfusionMeter()
    device = next(model.parameters()).device
    with torch.no_grad():
        for batch in DataLoader(dataset, batch_size=batch_size, shuffle=False):
            cam = method.score_map(model, batch["image"].to(device))[0].cpu()
            for c, m, box in zip(cam.numpy(), batch["mask"].numpy(), batch.get("box", [None] * len(cam))):
                if box is not None:  # a ROI model: its map pasted into the full frame
                    c = paste_roi(c, Box(*box.tolist()), m.shape)
                valid = m != IGNORE_INDEX
                meter.update(c[valid], m[valid] == 1)
    model.train()
    return meter.report()


def _check_same_run(saved: dict, cfg: TrainConfig, run: dict, out: Path) -> None:
    """Refuse to resume with another config or schedule: the result would be neither run."""
    diffs = config_differences(saved["config"], cfg)
    diffs += [f"{k} {saved['run'].get(k)!r} saved, {run[k]!r} now" for k in ("stop_at", "init")
              if saved["run"].get(k) != run[k]]
    if diffs:
        raise ValueError(f"cannot resume {str(out)!r} with different settings: {'; '.join(diffs)} "
                         "(resume with the saved ones, or start over with --overwrite)")


def _skip_batches(it, n: int) -> None:
    """Advance a fresh DataLoader iterator by ``n`` batches; through the sampler alone where torch allows, so
    that the skipped images are not loaded (the streams they would draw from are restored afterwards anyway)."""
    advance = getattr(it, "_next_index", None) or it.__next__
    for _ in range(n):
        advance()


def train(cfg: TrainConfig, data: str | Path, out: str | Path, progress: bool = True,
          stop_at: int | None = None, init: str | Path | None = None, *, save_every: int | None = None,
          resume: bool = False, overwrite: bool = False) -> Path:
    """Train and write ``out/model.pt`` (state dict), ``out/config.json`` and ``out/log.jsonl``.

    ``stop_at=N`` ends after N iterations of the full schedule and also writes
    ``out/state.pt`` (model, optimiser, step): a shared cls-only warm-up. ``init`` starts
    from such a state and runs the rest of the schedule — every method branches from the
    same warm-up, which is how the methods' runs share the first ``warmup_iterations``
    without paying for them again. Deterministic either way.

    A folder that already holds a run is refused unless ``overwrite`` (which removes that
    run's files first). Every ``save_every`` iterations (default
    :data:`~perception.training.state.DEFAULT_SAVE_EVERY`) and on Ctrl-C the run writes
    ``out/resume.pt``; ``resume=True`` continues from it (same ``cfg``, ``stop_at`` and
    ``init`` as saved, or a ValueError naming the differences) to the result the
    uninterrupted run gives, appending to its log. Ctrl-C raises
    :class:`~perception.training.state.TrainingInterrupted`, whose message says how to resume.

    A run that fails (an exception, not Ctrl-C) before its first saved weights or state leaves nothing behind:
    the ``config.json`` and ``log.jsonl`` it wrote are removed, and ``out`` too if the run made it and it is
    empty, so that the same command can run again without ``overwrite``.
    """
    out = Path(out)
    existed = out.exists()
    wrote = {"run": False, "checkpoint": False}  # this run's config.json and log.jsonl; its weights or a state
    try:
        return _train(cfg, data, out, progress, stop_at, init, save_every, resume, overwrite, wrote)
    except Exception:
        if wrote["run"] and not wrote["checkpoint"]:  # a failed first batch: nothing a re-run should trip on
            for name in ("config.json", "log.jsonl"):
                (out / name).unlink(missing_ok=True)
        _remove_if_made_and_empty(out, existed)
        raise
    except BaseException:  # Ctrl-C: the run's files stay (the message says what to do); an empty new folder goes
        _remove_if_made_and_empty(out, existed)
        raise


def _remove_if_made_and_empty(out: Path, existed: bool) -> None:
    if not existed and out.is_dir() and not out.is_symlink() and not any(out.iterdir()):
        out.rmdir()


def _train(cfg: TrainConfig, data: str | Path, out: Path, progress: bool, stop_at: int | None,
           init: str | Path | None, save_every: int | None, resume: bool, overwrite: bool, wrote: dict) -> Path:
    if stop_at is not None and not 1 <= stop_at <= cfg.warmup_iterations:
        raise ValueError(f"stop_at must be in [1, warmup_iterations={cfg.warmup_iterations}], got {stop_at!r}")
    save_every = DEFAULT_SAVE_EVERY if save_every is None else save_every
    if not isinstance(save_every, int) or save_every < 1:
        raise ValueError(f"save_every must be an integer >= 1, got {save_every!r}")
    check_run_folder(out, overwrite, resume)
    run = {"data": str(data), "stop_at": stop_at, "init": str(Path(init).resolve()) if init is not None else None,
           "save_every": save_every}
    saved = load_resume_state(out) if resume else None
    if saved is not None:
        _check_same_run(saved, cfg, run, out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    method = make_method(cfg)
    model = method.build_model()
    method.prepare(model)  # a stage-2 method loads its teacher (and may start the model from it)
    state = load_branch_state(init, cfg, model) if init is not None and saved is None else None
    start = saved["start"] if saved is not None else state["step"] if state is not None else 0
    if saved is not None:
        model.load_state_dict(saved["model"], strict=True)
    gen = torch.Generator().manual_seed(cfg.seed + 7919 * start)  # a branch draws fresh, seeded batches
    train_gen = torch.Generator().manual_seed(cfg.seed + 1 + 7919 * start)
    colour = ColourJitter.at_strength(cfg.colour_augment) if cfg.colour_augment else None
    augment, roi = Augment(crop=cfg.image_size, colour=colour), cfg.roi_spec
    if method.reads_train_masks:  # the upper bound: the only method that sees train masks
        train_set = LiquidSegmentationDataset(data, "train", augment=augment, full_supervision=True,
                                              generator=train_gen, roi=roi, roi_size=cfg.image_size,
                                              hard_negatives=cfg.hard_negatives,
                                              onset_positives=cfg.onset_positives)
    else:
        train_set = LiquidClassificationDataset(data, "train", augment=augment, generator=train_gen,
                                                roi=roi, roi_size=cfg.image_size, hard_negatives=cfg.hard_negatives,
                                                onset_positives=cfg.onset_positives,
                                                source_body=cfg.body_background)
    split = evaluation_split(data, cfg.select)
    val_full = LiquidSegmentationDataset(data, split, roi=cfg.roi_spec, roi_size=cfg.image_size)
    pick = np.random.default_rng(cfg.seed).choice(len(val_full), min(cfg.eval_images, len(val_full)), replace=False)
    val_set = Subset(val_full, sorted(pick.tolist()))
    selector = CheckpointSelector(cfg.select, split, out, saved.get("selection") if saved is not None else None)
    if cfg.paired_batches:
        sampler = PairedBatchSampler(train_set.records, cfg.batch_size, gen, shared_draws=cfg.shared_pair_augment)
        loader = DataLoader(train_set, batch_sampler=sampler)
    else:
        loader = DataLoader(train_set, batch_size=cfg.batch_size, shuffle=True, drop_last=True, generator=gen)

    device = torch.device(cfg.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"config device {cfg.device!r}: no CUDA device is available here")
    model.to(device)  # before the optimiser, so that loaded optimiser state lands on the same device
    groups = model.param_groups(cfg.lr_backbone, cfg.lr_head, cfg.weight_decay)
    base_lrs = [g["lr"] for g in groups]
    optim = torch.optim.AdamW(groups)
    warm_start = 0  # where the learning-rate warm-up starts: a fresh optimiser warms up again
    if saved is not None:
        optim.load_state_dict(saved["optim"])
        warm_start = saved["warm_start"]
    elif state is not None:
        if state.get("model_class") == type(model).__name__ and "optim" in state:
            optim.load_state_dict(state["optim"])
        else:
            warm_start = start
    method.to(device)
    ema = WeightAverage(model, cfg.ema_decay) if cfg.ema_decay else None  # what is evaluated and saved, if on
    if ema is not None and saved is not None:
        ema.load_state_dict(saved["ema"])
    scored = ema.model if ema is not None else model
    end = stop_at if stop_at is not None else cfg.iterations
    if saved is None:
        if overwrite:
            clear_run(out)  # only now, once the data and config have been read without error
        wrote["run"] = True
        atomic_write_text(out / "config.json", json.dumps(dataclasses.asdict(cfg), indent=2))
    # the shared warm-up's curve (so the branch's log is the whole run), or the log up to the saved state:
    # lines after it are for iterations the resume does again, and would be there twice
    records: list[dict] = list(saved["log"]) if saved is not None else list(state.get("log", [])) if state else []
    atomic_write_text(out / "log.jsonl", "".join(json.dumps(rec) + "\n" for rec in records))
    log = (out / "log.jsonl").open("a")
    step = saved["step"] if saved is not None else start
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=end - start, initial=step - start, desc=f"train {cfg.method}", unit="it",
                   dynamic_ncols=True)
    loader_gens = {"sampler": gen, "augment": train_gen}  # drawn from by the batch-drawing thread only
    method_gens = {f"method.{k}": g for k, g in vars(method).items() if isinstance(g, torch.Generator)}
    gens = {**loader_gens, **method_gens}
    loader_rng: dict = {}  # the loader generators' states right after the batch being trained on was drawn
    resumed = None  # the interrupted epoch's iterator, at the saved batch
    if saved is not None:
        restore_rng(saved["epoch_rng"], gens)
        resumed = iter(loader)
        _skip_batches(resumed, saved["epoch_pos"])
        epoch_rng, epoch_pos = saved["epoch_rng"], saved["epoch_pos"]
        restore_rng(saved["rng"], gens)
    last_saved = saved["step"] if saved is not None else None
    t0 = time.perf_counter() - (saved["elapsed_s"] if saved is not None else 0.0)

    def current_rng() -> dict:
        """Every stream as the one-thread loop would have left it after this batch: the loader's generators have
        moved on to the next batch on the drawing thread, so theirs are the states recorded with this batch."""
        rng = capture_rng(method_gens)
        rng["generators"] = {**rng["generators"], **loader_rng}
        return rng

    def prepare(batch: dict) -> dict:
        """On the batch-drawing thread: the batch on the device, with the method's per-batch targets."""
        batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
        return {**batch, **method.batch_targets(batch)}

    def save_state() -> None:
        atomic_save({"kind": "pourit-train-resume/1", "config": dataclasses.asdict(cfg), "run": run,
                     "step": step, "start": start, "warm_start": warm_start,
                     "model": model.state_dict(), "optim": optim.state_dict(), "log": records,
                     "rng": current_rng(), "epoch_rng": epoch_rng, "epoch_pos": epoch_pos,
                     "selection": selector.state(), "elapsed_s": time.perf_counter() - t0,
                     **({"ema": ema.state_dict()} if ema is not None else {})}, out / RESUME_FILE)

    model.train()
    with deferred_sigint() as interrupt:
        try:
            while step < end:
                if resumed is not None:
                    it, resumed = resumed, None
                else:  # the streams the sampler draws this epoch's order from, for a resume within it
                    epoch_rng, epoch_pos, it = capture_rng(gens), 0, iter(loader)
                with PrefetchedEpoch(it, prepare, loader_gens) as epoch:  # the next batch is drawn beside this step
                    for item in epoch:
                        if step >= end:
                            break
                        epoch_pos += 1
                        batch, loader_rng = item.batch, item.loader_rng
                        for g, lr in zip(optim.param_groups, base_lrs):
                            g["lr"] = lr * learning_rate_factor(step, cfg, warm_start)
                        labels = batch["label"]
                        loss, logits, parts = method.losses(model, batch, step)
                        optim.zero_grad(set_to_none=True)
                        loss.backward()
                        optim.step()
                        if ema is not None:
                            ema.update(model)
                        acc = float(((logits.detach().reshape(-1) > 0) == (labels > 0.5)).float().mean())
                        rec = {
                            "step": step,
                            "loss": float(loss.detach()),
                            **{k: float(v.detach()) for k, v in parts.items()},
                            "acc": acc,
                            "lr_head": optim.param_groups[1]["lr"],
                            "elapsed_s": time.perf_counter() - t0,
                        }
                        step += 1
                        if step % cfg.eval_every == 0 or step == end:
                            rec["val_mIoU"] = evaluate_score_maps(method, scored, val_set)["mIoU"]
                            rec.update(selector.update(rec["step"], rec["val_mIoU"], scored))
                            atomic_save({k: v.cpu() for k, v in scored.state_dict().items()}, out / "model.pt")
                            wrote["checkpoint"] = True
                        log.write(json.dumps(rec) + "\n")
                        log.flush()
                        records.append(rec)
                        if bar is not None:
                            bar.update(1)
                            shown = {"loss": f"{rec['loss']:.3f}", "acc": f"{acc:.2f}"}
                            if "val_mIoU" in rec:
                                shown["val_mIoU"] = f"{rec['val_mIoU']:.1f}"
                            bar.set_postfix(shown)
                        if step < end and (step % save_every == 0 or interrupt.requested):
                            save_state()
                            last_saved = step
                            wrote["checkpoint"] = True
                        if interrupt.requested and step < end:
                            raise TrainingInterrupted(_interrupted(out, last_saved, save_every),
                                                      terminated=interrupt.terminated)
        except TrainingInterrupted:
            raise
        except KeyboardInterrupt:  # a second Ctrl-C, mid-iteration: the last periodic state is what there is
            raise TrainingInterrupted(_interrupted(out, last_saved, save_every),
                                      terminated=interrupt.terminated) from None
        finally:
            log.close()
            if bar is not None:
                bar.close()
        wrote["checkpoint"] = True  # the schedule ran to its end: a failure from here on is not a first batch's
        model.cpu()
        scored.cpu()
        last_eval = next((r for r in reversed(records) if "val_mIoU" in r), {})
        picked = selector.finish(scored, last_eval.get("step", step - 1), last_eval.get("val_mIoU"))
        if picked is not None and progress:
            print(f"pourit train: {picked} (see {out / 'selection.json'})")
        if stop_at is not None:
            atomic_save({"model": model.state_dict(), "optim": optim.state_dict(), "step": step, "log": records,
                         "model_class": type(model).__name__, "config": dataclasses.asdict(cfg)}, out / "state.pt")
        (out / RESUME_FILE).unlink(missing_ok=True)  # finished: nothing to resume, and the folder says so
    return out / "model.pt"


def _interrupted(out: Path, last_saved: int | None, save_every: int) -> str:
    """The one line an interrupted training ends with: where its state is and how to go on."""
    if last_saved is None:
        return (f"training interrupted before its first saved state (every {save_every} iterations): "
                f"nothing to resume; start again with `pourit train --overwrite --out {out}`")
    return (f"training interrupted; state saved at iteration {last_saved} in {str(out / RESUME_FILE)!r}: "
            f"continue with `pourit train --resume {out}`")
