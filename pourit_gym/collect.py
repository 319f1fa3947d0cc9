"""Semi-automatic data collection: the PourIt! sim dataset (paper Sec. 3.1, Fig. 2).

The paper needs only image-level labels because the *same* pouring motion is
executed twice, once with a full and once with an empty source container: the
full run's frames with liquid in the air are positives, the empty run's frames
at the same instants are negatives that differ from them only by the liquid.
Here the simulator plays the human: a scripted pourer (the ``driver``,
the pose-only pourer in ``pourit collect``) drives the full episode, its
actions are replayed after ``reset(seed, {"liquid_ml": 0})``
(every random draw, hence the robot's trajectory and the scene, is identical),
and "liquid is flowing" is decided from the simulator's own liquid mask
(at least ``min_liquid_pixels`` visible stream pixels outside both containers),
not from time. Tap scenes (a faucet over the target, on / off, same seed) add
variety. Each positive is kept together with its negative partner, so every
split is exactly balanced and every pair survives into the final set.

Hard negatives (train only, ``hard_negatives_per_episode`` per pour, 3 by default, none in the small preset): a tilted
frame of the *full* run with no liquid in the air — before the stream starts
(full source) or after it stops (the target holds the liquid) — beside the empty
run at the same instant, both labelled 0 and marked ``"hard_negative": true``.
A positive shows the containers' contents as well as the stream, its twin
neither; these pairs take that second cue for the label away, and they are the frames a
controller spends most of its time on — the shipped PourIt!'s fifth round reads them
(docs/perception.md, "Perception on loop frames"). They come last in the
manifest and from a generator of their own, so every other record and file is
byte-identical to a dataset made without them (and training reads them only
with the config key ``hard_negatives``).

Onset positives (train only, ``onset_positives_per_episode`` per pour, none by default: tried, not adopted): a
frame of the stream's first :data:`ONSET_STEPS` control steps — the thin first stream a controller must see before
it can correct the aim, and fewer than ``min_liquid_pixels`` visible pixels more often than not, so the positives'
spread rarely draws one — with at least :data:`ONSET_MIN_PIXELS` visible stream pixels, beside its empty twin; a
positive pair like any other, marked ``"onset_positive": true``. A generator of its own and the end of the manifest
(after the hard negatives), as the hard negatives have, so every other record and file is byte-identical to a
dataset made without them; training reads them only with the config key ``onset_positives``.

Layout written by :func:`collect` (paths in manifests are relative to the split
folder)::

    DIR/dataset.json                         version, seed, sizes, counts, generation time;
                                             per split: sizes, counts, scenes, split_settings
    DIR/{split}/manifest.jsonl               one JSON record per image
    DIR/{split}/images/NAME.png              RGB
    DIR/{split}/prev/NAME.png                the frame one control step before (optical flow)
    DIR/test_*/masks/NAME.png                ground-truth liquid mask, 0/255
    DIR/train/masks_full_supervision/NAME.png  only for the fully supervised upper bound;
                                             the train manifest does not reference them

``--overwrite`` with ``splits`` re-makes only those splits: it removes only what collect wrote for them (the
files its manifest lists or named as collect names them, the manifest, the split's contact sheet), leaves every
other file (the user's, the other splits) where it is, and ``dataset.json`` keeps the other splits' entries.

Episodes are independent jobs (one env per worker process, cached per scene and
motion), results come back in job order, and selection uses a seeded
generator, so the dataset is byte-identical for a given seed whatever the
number of workers.
"""

from __future__ import annotations

import json
import math
import re
import signal
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from perception.data.format import IN_PROGRESS, MASK_DIRS, SPLITS, DatasetError, manifest_lines
from perception.io.output_files import partial_path, write_text_atomic

from .registration import MAX_EPISODE_STEPS
from .scene_config import SceneConfig, resolve_scene
from .target_motion import MOTION_MODES

DATASET_VERSION = 1
PAPER_SIZES = {"train": 3354, "test_seen": 374, "test_unseen": 336, "validation": 240}  # validation: not in the paper
SMALL_SIZES = {"train": 24, "test_seen": 8, "test_unseen": 8, "validation": 8}
SPLIT_SCENES = {"train": "seen", "test_seen": "seen", "test_unseen": "unseen", "validation": "validation"}
TAP_STEPS = 40  # a tap runs for ~50 steps; its stream is steady from the first step
TILT_MIN = 0.5  # rad: frames are recorded only while the source is tilted
DRY_MARGIN = 3  # control steps between a hard negative and the first / last step with a stream
ONSET_STEPS = 6  # an onset positive is one of the first steps with liquid in flight (0.6 s at 10 Hz)
ONSET_MIN_PIXELS = 4  # visible stream pixels an onset positive must show (a few drops, not a hidden trickle)
# Disjoint episode-seed ranges: train and test_seen share the scene preset, never a seed.
_SEED_STRIDE = 10_000_000
_SPLIT_OFFSET = {"train": 0, "test_seen": 2_000_000, "test_unseen": 4_000_000, "validation": 6_000_000}
_KIND_OFFSET = {"pour": 0, "tap": 1_000_000}


@dataclass(frozen=True)
class CollectConfig:
    """What to collect. ``scene`` (a user's scene file) replaces the presets for every split, ``split_scenes``
    for one split each (``pourit collect --scene-for test_unseen=my.json``); ``splits`` makes only some splits
    (each split is made exactly as it is in a full dataset: its seeds and draws are its own)."""

    sizes: dict[str, int] = field(default_factory=lambda: dict(PAPER_SIZES))
    seed: int = 0
    tap_fraction: float = 0.17
    frames_per_episode: int = 6
    frames_per_tap_episode: int = 4
    min_liquid_pixels: int = 15
    hard_negatives_per_episode: int = 3  # dry full-run frames per train pour (the shipped PourIt!'s round 5 reads them)
    onset_positives_per_episode: int = 0  # frames of the thin first stream per train pour (tried for round 5)
    scene: SceneConfig | None = None
    split_scenes: dict[str, SceneConfig] = field(default_factory=dict)
    splits: tuple[str, ...] = SPLITS

    def __post_init__(self) -> None:
        splits = tuple(self.splits) if isinstance(self.splits, (list, tuple)) else ()
        if not splits or len(set(splits)) != len(splits) or not set(splits) <= set(SPLITS):
            raise ValueError(f"splits must be one or more of {list(SPLITS)}, each once, got {self.splits!r}")
        object.__setattr__(self, "splits", tuple(s for s in SPLITS if s in splits))  # always in the usual order
        unknown = set(self.split_scenes) - set(SPLITS)
        if unknown:
            raise ValueError(f"split_scenes: unknown split(s) {sorted(unknown)}; expected some of {list(SPLITS)}")
        if set(self.sizes) != set(SPLITS):
            raise ValueError(f"sizes must give every split {list(SPLITS)}, got {sorted(self.sizes)}")
        for split, n in self.sizes.items():
            if not (isinstance(n, int) and n >= 2 and n % 2 == 0):
                raise ValueError(f"size of {split!r} must be an even integer >= 2 (balanced pairs), got {n!r}")
        if not 0.0 <= self.tap_fraction <= 0.5:
            raise ValueError(f"tap_fraction must be in [0, 0.5], got {self.tap_fraction!r}")
        for name in ("frames_per_episode", "frames_per_tap_episode", "min_liquid_pixels"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        for name in ("hard_negatives_per_episode", "onset_positives_per_episode"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0):
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 1_000_000):
            raise ValueError(f"seed must be an integer in [0, 1e6), got {self.seed!r}")

    @classmethod
    def small(cls, **changes: Any) -> CollectConfig:
        """A tiny dataset (24/8/8/8 images: train, test_seen, test_unseen, validation) for tests and smoke runs."""
        return cls(**{"sizes": dict(SMALL_SIZES), "hard_negatives_per_episode": 0, **changes})

    def scene_for(self, split: str) -> SceneConfig:
        if split in self.split_scenes:
            return self.split_scenes[split]
        return self.scene if self.scene is not None else resolve_scene(SPLIT_SCENES[split])

    def pairs_needed(self, split: str) -> dict[str, int]:
        n_pairs = self.sizes[split] // 2
        n_tap = int(round(self.tap_fraction * n_pairs))
        return {"pour": n_pairs - n_tap, "tap": n_tap}

    def episode_seed(self, split: str, kind: str, index: int) -> int:
        return self.seed * _SEED_STRIDE + _SPLIT_OFFSET[split] + _KIND_OFFSET[kind] + index


@dataclass(frozen=True)
class EpisodeJob:
    split: str
    kind: str  # "pour" or "tap"
    index: int
    seed: int
    motion: str
    scene: SceneConfig
    split_dir: str
    frames: int
    min_liquid_pixels: int
    hard_negatives: int  # dry pairs of the full run and its twin (train pours only; 0 elsewhere)
    onset_positives: int  # pairs of the stream's first steps and their twins (train pours only; 0 elsewhere)
    choice_seed: tuple[int, ...]
    driver: Callable[[], Any]  # a picklable factory of the policy that drives the full episode


# --- one episode (runs in a worker) ------------------------------------------------------
_ENVS: dict[tuple, Any] = {}


def _env(scene: SceneConfig, motion: str):
    """One env per (scene, motion) per process, built once: building is cheap, leaking clients is not."""
    key = (scene, motion)
    if key not in _ENVS:
        from .env import PourEnv

        _ENVS[key] = PourEnv(motion=motion, scene=scene, perception="none")
    return _ENVS[key]


def close_envs() -> None:
    while _ENVS:
        _ENVS.popitem()[1].close()


def _spread(rng: np.random.Generator, candidates: list[int], k: int) -> list[int]:
    """Up to ``k`` frames spread over the candidates: one random frame from each of k equal runs."""
    if len(candidates) <= k:
        return list(candidates)
    return sorted(int(rng.choice(chunk)) for chunk in np.array_split(np.asarray(candidates), k))


def _r(x: Any, nd: int = 6) -> Any:
    return np.round(np.asarray(x, dtype=float), nd).tolist()


def _frame_meta(env, t: int) -> dict[str, Any]:
    cam = env.camera
    true = env.true_poses()
    est = env.pose_estimates()
    return {
        "frame": t,
        "time": round(float(env.time), 6),
        "tilt": round(float(env.tilt_cmd), 6),
        "camera": {"width": cam.width, "height": cam.height, "K": _r(cam.K), "T_world_cam": _r(cam.T_world_cam)},
        "true_poses": {k: {"position": _r(p), "rotation": _r(R)} for k, (p, R) in true.items()},
        "pose_estimates": {
            k: {"position": _r(e.position), "rotation": _r(e.rotation), "size": _r(e.size),
                "velocity": _r(e.velocity), "stamp": round(float(e.stamp), 6)}
            for k, e in est.items()
        },
    }


def _run(env, seed: int, options: dict, actions: list[np.ndarray], wanted: set[int]) -> dict[int, Any]:
    """Reset and step through ``actions``, keeping (frame, metadata) after each step index in ``wanted``."""
    env.reset(seed=seed, options=options)
    kept: dict[int, Any] = {}
    if 0 in wanted:
        kept[0] = (env.render_frame(), _frame_meta(env, 0))
    for t, a in enumerate(actions, start=1):
        env.step(a)
        if t in wanted:
            kept[t] = (env.render_frame(), _frame_meta(env, t))
    return kept


def _drive(env, seed: int, driver: Callable[[], Any]) -> tuple[list[np.ndarray], list[int], list[int]]:
    """The full episode under the driver policy (no rendering): its actions, the steps with a stream, and the
    tilted steps with none in the air."""
    obs, _ = env.reset(seed=seed)
    pol = driver()
    pol.reset()
    actions, flowing, dry = [], [], []
    for t in range(1, MAX_EPISODE_STEPS + 1):
        a = np.asarray(pol.act(obs), dtype=np.float32)
        obs, _, terminated, _, info = env.step(a)
        actions.append(a)
        if env.tilt_cmd > TILT_MIN:
            (flowing if info["in_flight"] > 0 else dry).append(t)
        if terminated:
            break
    return actions, flowing, dry


def _dry_steps(rng: np.random.Generator, flowing: list[int], dry: list[int], k: int) -> list[int]:
    """Up to ``k`` tilted steps with no stream, half before the pour (full source, empty target) and half after
    it (the target holds the liquid): the contents a positive shows, without the stream it is labelled for."""
    if not flowing or k == 0:
        return []
    before = [t for t in dry if t <= flowing[0] - DRY_MARGIN]
    after = [t for t in dry if t >= flowing[-1] + DRY_MARGIN]
    return sorted(_spread(rng, before, (k + 1) // 2) + _spread(rng, after, k // 2))


def _onset_candidates(flowing: list[int], chosen: list[int]) -> list[int]:
    """The stream's first :data:`ONSET_STEPS` steps with liquid in flight that the positives did not draw."""
    drawn = set(chosen)
    return [t for t in flowing[:ONSET_STEPS] if t not in drawn]


def _write_png(path: Path, image: np.ndarray) -> None:
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"could not write {path}")


JobPairs = list[tuple[dict, dict]]


def run_job(job: EpisodeJob) -> tuple[JobPairs, JobPairs, JobPairs]:
    """Run one pair of episodes, write every candidate's files; return the (positive, negative) records, the
    hard-negative pairs (a dry frame of the full run, its empty twin; both label 0, marked ``hard_negative``) and the
    onset-positive pairs (a frame of the stream's first steps, its empty twin; marked ``onset_positive``)."""
    env = _env(job.scene, job.motion)
    rng = np.random.default_rng(list(job.choice_seed))
    dry_steps: list[int] = []
    onset_steps: list[int] = []
    if job.kind == "pour":
        actions, flowing, dry = _drive(env, job.seed, job.driver)
        chosen = _spread(rng, flowing, job.frames)
        # a generator of their own: the positives' draws (and so the rest of the dataset) do not move
        dry_steps = _dry_steps(np.random.default_rng([*job.choice_seed, 1]), flowing, dry, job.hard_negatives)
        onset_steps = _onset_candidates(flowing, chosen) if job.onset_positives else []
        variants = (("full", {}), ("empty", {"liquid_ml": 0.0}))
    else:
        actions = [np.zeros(4, dtype=np.float32)] * TAP_STEPS
        chosen = _spread(rng, list(range(2, TAP_STEPS + 1)), job.frames)
        variants = (("on", {"tap": True}), ("off", {"tap": False}))
    if not chosen:
        return [], [], []
    wanted = set(chosen) | set(dry_steps) | set(onset_steps)
    wanted |= {t - 1 for t in wanted}
    runs = []
    for variant, options in variants:
        kept = _run(env, job.seed, options, actions[: max(wanted)], wanted)
        ep = env.episode
        runs.append((variant, kept, {
            "liquid": ep.liquid.name, "source": ep.source.name, "target": ep.target.name,
            "background": ep.background.name, "volume_ml": round(float(ep.volume_ml), 3),
        }))
    split_dir = Path(job.split_dir)
    (pos_variant, pos_kept, _), (neg_variant, neg_kept, _) = runs
    pairs = []
    for t in chosen:
        if pos_kept[t][0].liquid_mask.sum() < job.min_liquid_pixels or neg_kept[t][0].liquid_mask.any():
            continue  # not clearly flowing (or, never seen, a "dry" frame with liquid): no pair
        pairs.append(_write_pair(job, split_dir, runs, t, (1, 0)))
    hard = []
    for t in dry_steps:
        if pos_kept[t][0].liquid_mask.any() or neg_kept[t][0].liquid_mask.any():
            continue  # a drop in the air after all: not a clean negative
        hard.append(_write_pair(job, split_dir, runs, t, (0, 0)))
    visible = [t for t in onset_steps
               if pos_kept[t][0].liquid_mask.sum() >= ONSET_MIN_PIXELS and not neg_kept[t][0].liquid_mask.any()]
    # a generator of its own (the other draws do not move), among the onset steps that show the stream
    onset = [_write_pair(job, split_dir, runs, t, (1, 0), onset=True)
             for t in _spread(np.random.default_rng([*job.choice_seed, 2]), visible, job.onset_positives)]
    return pairs, hard, onset


def _write_pair(job: EpisodeJob, split_dir: Path, runs: list, t: int, labels: tuple[int, int],
                onset: bool = False) -> tuple[dict, dict]:
    """Write both runs' files for step ``t``; their records (``labels``: (1, 0) a pair, (0, 0) a hard negative;
    ``onset``: the pair is an onset positive, both records marked)."""
    (pos_variant, _, _), (neg_variant, _, _) = runs
    recs = []
    for label, (variant, kept, ep_meta), partner in zip(labels, runs, (neg_variant, pos_variant)):
        name = f"{job.kind}_{job.index:05d}_t{t:03d}_{variant}.png"
        frame, meta = kept[t]
        _write_png(split_dir / "images" / name, frame.rgb)
        _write_png(split_dir / "prev" / name, kept[t - 1][0].rgb)
        _write_png(split_dir / MASK_DIRS[job.split] / name, frame.liquid_mask.astype(np.uint8) * 255)
        rec = {
            "file": f"images/{name}",
            "label": label,
            "kind": job.kind,
            "variant": variant,
            "pair": f"images/{job.kind}_{job.index:05d}_t{t:03d}_{partner}.png",
            "prev": f"prev/{name}",
            "liquid_pixels": int(frame.liquid_mask.sum()),
            **ep_meta,
            "motion": job.motion,
            "episode": job.index,
            "episode_seed": job.seed,
            **meta,
        }
        if labels == (0, 0):
            rec["hard_negative"] = True
        if onset:
            rec["onset_positive"] = True
        if job.split != "train":
            rec["mask"] = f"{MASK_DIRS[job.split]}/{name}"
        recs.append(rec)
    return recs[0], recs[1]


# --- the whole dataset --------------------------------------------------------------------
def _jobs(cfg: CollectConfig, out: Path, split: str, kind: str, start: int, count: int,
          driver: Callable[[], Any]) -> list[EpisodeJob]:
    split_id, kind_id = SPLITS.index(split), ("pour", "tap").index(kind)
    frames = cfg.frames_per_episode if kind == "pour" else cfg.frames_per_tap_episode
    train_pour = (split, kind) == ("train", "pour")
    hard = cfg.hard_negatives_per_episode if train_pour else 0
    onset = cfg.onset_positives_per_episode if train_pour else 0
    return [
        EpisodeJob(split, kind, i, cfg.episode_seed(split, kind, i), MOTION_MODES[i % len(MOTION_MODES)],
                   cfg.scene_for(split), str(out / split), frames, cfg.min_liquid_pixels, hard, onset,
                   (cfg.seed, split_id, kind_id, i), driver)
        for i in range(start, start + count)
    ]


def _plan(cfg: CollectConfig) -> dict[tuple[str, str], int]:
    """Episodes per (split, kind): the pairs needed over the frames per episode, plus 8 %."""
    plan = {}
    for split in cfg.splits:
        for kind, n in cfg.pairs_needed(split).items():
            per_ep = cfg.frames_per_episode if kind == "pour" else cfg.frames_per_tap_episode
            plan[(split, kind)] = math.ceil(n * 1.08 / per_ep) if n else 0
    return plan


def planned_episodes(cfg: CollectConfig) -> int:
    """How many episode pairs :func:`collect` will run at first (for a progress bar)."""
    return sum(_plan(cfg).values())


def _remove_pair_files(out: Path, split: str, pair: tuple[dict, dict]) -> None:
    for rec in pair:
        name = Path(rec["file"]).name
        for folder in ("images", "prev", MASK_DIRS[split]):
            (out / split / folder / name).unlink(missing_ok=True)


def _ours(out: Path) -> list[Path]:
    """What a dataset made in ``out`` may hold (what says that ``out`` holds one)."""
    return [out / s for s in SPLITS] + [out / "dataset.json", partial_path(out / "dataset.json"),
                                        out / "contact_sheets", out / IN_PROGRESS]


def check_output(out: str | Path, overwrite: bool) -> None:
    """Refuse, before any work, an ``out`` that :func:`collect` must not write to.

    Overwriting removes only what a dataset made, and only from a folder that a dataset's ``dataset.json`` or
    marker says is one: a folder of the user's own that happens to hold a ``train/`` is refused, never emptied.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output {str(out)!r} exists and is not a directory")
    present = [p for p in _ours(out) if p.exists()]
    if not present:
        return
    if not ((out / "dataset.json").is_file() or (out / IN_PROGRESS).is_file()):
        raise ValueError(f"output directory {str(out)!r} holds {present[0].name!r} but no dataset.json: it is "
                         "not a dataset made by `pourit collect`, so it is left alone; choose another --out")
    if not overwrite:
        what = "a half-made dataset (an interrupted collect)" if (out / IN_PROGRESS).exists() else "a dataset"
        raise ValueError(f"output directory {str(out)!r} already holds {what}; pass overwrite (--overwrite)")


# what collect names the files it writes (_write_pair), and the folders of a split it writes them in
_TOOL_FILE = re.compile(r"(pour|tap)_\d{5,}_t\d{3,}_(full|empty|on|off)\.png")
_FILE_DIRS = ("images", "prev", *sorted(set(MASK_DIRS.values())))
# what made a split, per split in dataset.json ("split_settings")
_SETTINGS = ("seed", "tap_fraction", "frames_per_episode", "frames_per_tap_episode", "min_liquid_pixels",
             "hard_negatives_per_episode", "onset_positives_per_episode")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None


def _unfinished(out: Path) -> set[str]:
    """The splits a half-made dataset in ``out`` has not finished (its marker's; every split if it does not say)."""
    if not (out / IN_PROGRESS).exists():
        return set()
    marker = _read_json(out / IN_PROGRESS)
    splits = marker.get("splits") if isinstance(marker, dict) else None
    if isinstance(splits, list) and splits and all(isinstance(s, str) and s in SPLITS for s in splits):
        return set(splits)
    return set(SPLITS)


def _kept_splits(out: Path, remake: set[str]) -> dict[str, dict[str, Any]]:
    """What ``dataset.json`` says of each finished split that is not re-made: {split: {key: its entry}}."""
    meta = _read_json(out / "dataset.json") if (out / "dataset.json").exists() else {}
    sizes = meta.get("sizes") if isinstance(meta, dict) else None
    if not isinstance(sizes, dict):
        left = [s for s in SPLITS if s not in remake and (out / s).exists()]
        if left:
            raise ValueError(f"{out / 'dataset.json'} is unreadable or malformed, so the split(s) {left} that this "
                             "collect leaves alone could not be described in the new one: collect them too "
                             "(--splits), or move them out of the folder")
        return {}

    def entry(key: str, split: str) -> Any:
        value = meta.get(key)
        return value.get(split) if isinstance(value, dict) else None

    kept = {}
    for split in SPLITS:
        if split in sizes and split not in remake:
            settings = entry("split_settings", split)  # a dataset.json of before split_settings: its own fields
            kept[split] = {"sizes": sizes[split], "counts": entry("counts", split), "scenes": entry("scenes", split),
                           "split_settings": settings or {k: meta[k] for k in _SETTINGS if k in meta}}
    return kept


def _remove_split(out: Path, split: str) -> None:
    """Remove what collect wrote for ``split``: the files its manifest lists and those named as collect names them
    (in the split's file folders), the manifest, the split's contact sheet. Every other file is the user's and
    stays; a folder is removed only if it is left empty."""
    d = out / split
    listed: set[str] = set()
    try:
        for _, rec, _ in manifest_lines(d)[1]:
            if isinstance(rec, dict):
                listed.update(Path(rec[k]).name for k in ("file", "prev", "mask") if isinstance(rec.get(k), str))
    except DatasetError:
        pass  # no manifest (a half-made split) or an unreadable one: the file names say which files are collect's
    for folder in _FILE_DIRS:
        if (d / folder).is_dir():
            for p in (d / folder).iterdir():
                if (p.name in listed or _TOOL_FILE.fullmatch(p.name)) and (p.is_file() or p.is_symlink()):
                    p.unlink()
            _remove_if_empty(d / folder)
    for p in (d / "manifest.jsonl", partial_path(d / "manifest.jsonl"), out / "contact_sheets" / f"{split}.png"):
        p.unlink(missing_ok=True)
    _remove_if_empty(d)
    _remove_if_empty(out / "contact_sheets")


def _remove_if_empty(folder: Path) -> None:
    if folder.is_dir() and not folder.is_symlink() and not any(folder.iterdir()):
        folder.rmdir()


def _prepare(out: Path, overwrite: bool, cfg: CollectConfig) -> dict[str, dict[str, Any]]:
    """Make ``out`` ready (:func:`check_output` first), marked as a dataset in the making (:data:`IN_PROGRESS`);
    return the entries of ``dataset.json`` for the finished splits that are left alone (:func:`_kept_splits`).

    Re-made are the splits of ``cfg`` and those a half-made dataset there had not finished (the old marker's): what
    collect wrote for them is removed (:func:`_remove_split`), nothing else. The marker names them all before the
    first removal, so an interrupted collect leaves a folder that a later one knows as half-made, and how far.
    """
    check_output(out, overwrite)
    remake = set(cfg.splits) | _unfinished(out)
    kept = _kept_splits(out, remake)  # may refuse: before anything changes
    out.mkdir(parents=True, exist_ok=True)
    marker = {"splits": [s for s in SPLITS if s in remake], "seed": cfg.seed,
              "note": "collect has not finished: half-made dataset"}
    write_text_atomic(out / IN_PROGRESS, json.dumps(marker) + "\n")  # a torn marker would mark every split
    partial_path(out / "dataset.json").unlink(missing_ok=True)
    for split in SPLITS:
        if split in remake:
            _remove_split(out, split)
    for split in cfg.splits:
        for folder in ("images", "prev", MASK_DIRS[split]):
            (out / split / folder).mkdir(parents=True, exist_ok=True)
    return kept


def _quiet_worker() -> None:
    """Ctrl-C reaches the whole process group: workers end silently, and the parent reports it in one line. SIGTERM
    too ends a worker at once (a forked worker would otherwise inherit the parent's handler, pourit's, which raises)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def collect(
    out: str | Path,
    config: CollectConfig | None = None,
    *,
    driver: Callable[[], Any],
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Make the dataset in ``out``; returns the summary of what it made, which ``dataset.json`` holds too.

    With ``overwrite``, only the splits of ``config`` are re-made (:func:`_prepare`): every other split and file
    in ``out`` stays as it is, and ``dataset.json`` keeps the other splits' entries (``sizes``, ``counts``,
    ``scenes``, ``split_settings``) beside the new ones; its other fields are this collect's.

    Episodes are planned with a small margin over the pairs each split needs;
    if the margin is not enough (a pour that never flowed), more episodes run,
    still deterministically. Surplus pairs are dropped by a seeded draw, files
    and all.

    ``driver`` makes the policy that drives each full episode (``driver()`` per
    episode, with ``reset()``/``act(obs)``); it must be picklable for ``workers > 1``
    (a class or a module-level function). ``pourit collect`` passes the pose-only pourer.
    """
    cfg = config or CollectConfig()
    if not callable(driver):
        raise ValueError(f"driver must be a callable that makes a policy (e.g. PoseOnlyPourer), got {driver!r}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    out = Path(out)
    t0 = time.perf_counter()
    kept = _prepare(out, overwrite, cfg)
    pools: dict[tuple[str, str], list] = {}
    hard: dict[str, list] = {split: [] for split in cfg.splits}  # every one is kept: no draw, no surplus
    onset: dict[str, list] = {split: [] for split in cfg.splits}  # the same
    next_index: dict[tuple[str, str], int] = {}
    todo: list[EpisodeJob] = []
    for (split, kind), count in _plan(cfg).items():
        pools[(split, kind)] = []
        todo += _jobs(cfg, out, split, kind, 0, count, driver)
        next_index[(split, kind)] = count
    pool = ProcessPoolExecutor(max_workers=workers, initializer=_quiet_worker) if workers > 1 else None
    episodes = 0
    try:
        for _round in range(20):
            if not todo:
                break
            results = pool.map(run_job, todo, chunksize=1) if pool else map(run_job, todo)
            for job, (pairs, hard_pairs, onset_pairs) in zip(todo, results):
                pools[(job.split, job.kind)].extend(pairs)
                hard[job.split].extend(hard_pairs)
                onset[job.split].extend(onset_pairs)
                episodes += 1
                if progress:
                    progress(1)
            todo = []
            for (split, kind), n in ((k, cfg.pairs_needed(k[0])[k[1]]) for k in pools):
                short = n - len(pools[(split, kind)])
                if short > 0:
                    per_ep = cfg.frames_per_episode if kind == "pour" else cfg.frames_per_tap_episode
                    count = math.ceil(short * 1.3 / per_ep) + 1
                    todo += _jobs(cfg, out, split, kind, next_index[(split, kind)], count, driver)
                    next_index[(split, kind)] += count
        if todo:
            raise RuntimeError("could not collect enough flowing frames after 20 rounds of episodes")
    except BaseException:  # Ctrl-C, or SIGTERM, which reaches the parent only: the running episodes are stopped,
        if pool:  # not waited for (shutdown below would wait for them, and they would go on writing files)
            for proc in list((getattr(pool, "_processes", None) or {}).values()):
                if proc.is_alive():
                    proc.terminate()
        raise
    finally:
        if pool:
            pool.shutdown(cancel_futures=True)  # interrupted: the queued episodes never start
        else:
            close_envs()

    summary: dict[str, Any] = {"version": DATASET_VERSION, "seed": cfg.seed, "sizes": {}, "counts": {}}
    for split in cfg.splits:
        chosen: list[dict] = []
        for kind, n in cfg.pairs_needed(split).items():
            candidates = pools[(split, kind)]
            rng = np.random.default_rng([cfg.seed, SPLITS.index(split), ("pour", "tap").index(kind), 99])
            keep = set(rng.choice(len(candidates), size=n, replace=False).tolist()) if n else set()
            for i, pair in enumerate(candidates):
                if i in keep:
                    chosen.extend(pair)
                else:
                    _remove_pair_files(out, split, pair)
        chosen.extend(rec for pair in hard[split] for rec in pair)  # last: the records before them do not move
        chosen.extend(rec for pair in onset[split] for rec in pair)  # after them, for the same reason
        write_text_atomic(out / split / "manifest.jsonl", "".join(json.dumps(rec, sort_keys=True) + "\n"
                                                                  for rec in chosen))
        summary["sizes"][split] = len(chosen)
        summary["counts"][split] = _counts(chosen)
    summary.update(
        scenes={s: cfg.scene_for(s).name for s in cfg.splits},
        tap_fraction=cfg.tap_fraction,
        frames_per_episode=cfg.frames_per_episode,
        frames_per_tap_episode=cfg.frames_per_tap_episode,
        min_liquid_pixels=cfg.min_liquid_pixels,
        hard_negatives_per_episode=cfg.hard_negatives_per_episode,
        onset_positives_per_episode=cfg.onset_positives_per_episode,
        episodes=episodes,
        workers=workers,
        generation_seconds=round(time.perf_counter() - t0, 1),
        mask_dirs=MASK_DIRS,
    )
    meta = dict(summary)
    made = {s: {"sizes": summary["sizes"][s], "counts": summary["counts"][s], "scenes": summary["scenes"][s],
                "split_settings": {k: getattr(cfg, k) for k in _SETTINGS}} for s in cfg.splits}
    splits = {**kept, **made}
    for key in ("sizes", "counts", "scenes", "split_settings"):
        meta[key] = {s: splits[s][key] for s in SPLITS if s in splits and splits[s][key] is not None}
    write_text_atomic(out / "dataset.json", json.dumps(meta, indent=2, sort_keys=True) + "\n")  # last, whole ...
    (out / IN_PROGRESS).unlink()  # ... and only then is the dataset finished
    return summary


def _counts(records: list[dict]) -> dict[str, Any]:
    def tally(key: str) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in records:
            out[str(r[key])] = out.get(str(r[key]), 0) + 1
        return dict(sorted(out.items()))

    return {"label": tally("label"), "kind": tally("kind"), "liquid": tally("liquid"),
            "hard_negative": sum(1 for r in records if r.get("hard_negative")),
            "onset_positive": sum(1 for r in records if r.get("onset_positive"))}
