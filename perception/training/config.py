"""The training recipe of every learned perception method, as one frozen config (and the JSON it is saved as).

It is torch-free on import, so that the CLI can read :data:`DEFAULT_CONFIG` without paying for torch. A checkpoint's
``.json`` (and a run folder's ``config.json``) is a dumped :class:`TrainConfig`, flat: :meth:`TrainConfig.from_dict`
reads it back, which is how :class:`perception.segmenter.LearnedSegmenter` knows which method and model to build.
A shipped checkpoint's JSON also names the recipe that made it (:data:`PROVENANCE_KEYS`), which the config ignores.

A stage config in ``perception/recipes/stages/`` is written with its settings grouped (:data:`GROUPS`), and may
``"extends"`` another file (a path relative to it; chains of them are followed, a group merges key by key over its
parent's)::

    {"extends": "base_cnn.json", "method": "pourit",
     "schedule": {"warmup_iterations": 1000}, "losses": {"flip_equivariance": 1.0}}

:meth:`TrainConfig.from_file` reads both forms: a file with ``extends`` or a group is grouped, any other is flat.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from perception.geometry.roi import RoiSpec
from perception.io.json_files import read_json_file
from perception.registry import METHODS, RECIPES

STAGE_CONFIGS = RECIPES / "stages"  # the stage configs the recipes (perception/recipes/KEY.json) train with
DEFAULT_CONFIG = STAGE_CONFIGS / "pourit_b0.json"  # `pourit train` without --config: the paper's MiT-B0 stage

SELECT_CHOICES = ("last", "best_validation")  # which weights a run's model.pt holds
# what a branch must share with its warm-up (``pourit train --init``): architecture, input, budget and seed
ARCH_KEYS = ("backbone", "last_stride", "third_stride", "dilations", "image_size", "roi", "roi_margin", "pooling",
             "topk_fraction", "iterations", "warmup_iterations", "seed")

# the groups of a grouped config file: every field of TrainConfig but ``method`` (which stays at the top) is in
# exactly one. "experimental" holds what was tried and not adopted: it works, and no shipped recipe sets it.
GROUPS: dict[str, tuple[str, ...]] = {
    "model": ("backbone", "last_stride", "third_stride", "dilations", "image_size", "roi", "roi_margin", "pooling",
              "topk_fraction", "decoder_stride"),
    "optimiser": ("batch_size", "lr_backbone", "lr_head", "weight_decay", "poly_power"),
    "schedule": ("iterations", "warmup_iterations", "lr_warmup_iterations", "eval_every", "eval_images", "threads",
                 "device", "seed"),
    "losses": ("contrast_eps", "use_pos", "use_neg", "contrast_weight", "flip_equivariance"),
    "augmentation": ("paired_batches", "shared_pair_augment", "colour_augment", "hard_negatives",
                     "onset_positives"),
    "stage2": ("teacher_checkpoint", "pseudo_low", "pseudo_high", "par_colour_scale", "par_resolution",
               "student_init", "body_background"),
    "selection": ("select",),
    "experimental": ("scale_equivariance", "equivariance_scale", "erase_weight", "erase_start", "ema_decay"),
}
TOP_LEVEL = ("method",)  # the fields a grouped file states outside any group
# a grouped file's other top-level keys: its parent, and a line saying what it is for (not a setting)
FILE_KEYS = ("extends", "description")
# a shipped checkpoint's JSON says which recipe, seed and stage made it (perception/recipes/); not settings
PROVENANCE_KEYS = ("recipe", "recipe_seed", "recipe_stage")


@dataclass(frozen=True)
class TrainConfig:
    method: str = "pourit"  # a training method of perception.registry.METHODS
    backbone: str = "mit_b0"
    last_stride: int = 1
    third_stride: int = 2
    dilations: tuple[int, ...] | None = None  # the CNN's four stage dilations (None: its default 1, 2, 4, 8)
    image_size: int = 256  # network input: the whole frame, or the ROI resized to this
    roi: bool = False  # crop the pose-guided ROI (perception/geometry/roi.py) instead of the whole frame
    roi_margin: float = 0.01
    pooling: str = "max"  # classifier pooling: "max" (reference) or "topk"
    topk_fraction: float = 0.05
    batch_size: int = 8
    iterations: int = 1200
    warmup_iterations: int = 600  # cls-only iterations before the contrast terms start (the classifier must work first)
    lr_warmup_iterations: int = 50
    lr_backbone: float = 4e-4
    lr_head: float = 4e-3
    weight_decay: float = 0.01
    poly_power: float = 0.9
    contrast_eps: float = 0.7
    use_pos: bool = True
    use_neg: bool = True
    contrast_weight: float = 1.0  # weight of L_pos and L_neg (the paper: 1)
    eval_every: int = 300
    eval_images: int = 96
    threads: int = 1
    paired_batches: bool = True
    # also train on the dataset's hard negatives: tilted frames of the full run with no stream, beside their empty
    # twins (label 0 both), so that the containers' contents are no cue for "liquid flowing" (pourit_gym/collect.py)
    hard_negatives: bool = False
    # also train on its onset positives: frames of the stream's first steps (a thin first stream, which the
    # positives' spread rarely draws) beside their empty twins, a positive pair like any other
    onset_positives: bool = False
    seed: int = 0
    device: str = "cpu"  # "cuda" trains on a GPU (B1 at 512² is a GPU job); checkpoints are saved for the CPU
    # augmentation (perception/data/datasets.py, perception/data/colour.py); the defaults keep the shipped recipe's
    # draws
    shared_pair_augment: bool = False  # a positive and its empty twin get one draw (box, rescale, crop, flip, colour)
    colour_augment: float = 0.0  # colour jitter strength in [0, 1]: 1 = hue ±180°, saturation ±50 %, ... (0: off)
    flip_equivariance: float = 0.0  # weight of |CAM(x) - flip(CAM(flip x))| (CAM methods; 0: off)
    scale_equivariance: float = 0.0  # weight of |resize(CAM(x)) - CAM(resize x)| (CAM methods; 0: off)
    equivariance_scale: float = 0.75  # the factor x is shrunk by for the scale term
    erase_weight: float = 0.0  # weight of the liquid score of each positive with its CAM erased (CAM methods; 0: off)
    erase_start: int = 200  # iteration the erasing term starts at (the CAM must mean something first)
    # stage 2 (perception/methods/self_training.py): a dense head on a frozen CAM teacher's refined pseudo labels
    teacher_checkpoint: str | None = None  # the stage-1 model.pt (its config beside it names the CAM method)
    pseudo_low: float = 0.35  # refined CAM < low: background; >= high: liquid; between: ignored
    pseudo_high: float = 0.55
    # PAR (perception/cam/refinement.py) of the teacher's map before thresholding: its colour scale (smaller: colour
    # edges stop the diffusion sooner; AFA's 0.3) and the resolution it runs at, as a fraction of the input (AFA's 0.5)
    par_colour_scale: float = 0.3
    par_resolution: float = 0.5
    student_init: str = "teacher"  # "teacher": the student's encoder and classifier start as the teacher's
    # > 0: a positive's pseudo labels are background inside the source's estimated body, its radius times this (the
    # liquid a source holds is no stream; perception/geometry/body.py); 0: off. Needs roi.
    body_background: float = 0.0
    decoder_stride: int = 4  # dense head's output stride: 4 (SegFormer head) or 2 (plus an image skip, thin streams)
    # the weights evaluated and saved: an exponential moving average of the trained ones when > 0 (0: off)
    ema_decay: float = 0.0
    # which weights model.pt holds (perception/training/selection.py)
    select: str = "last"  # "last", or "best_validation": the best val_mIoU on the dataset's validation split

    def __post_init__(self) -> None:
        from perception.models.classifier import BACKBONES  # torch: only when a config is built, not on import

        if self.method not in METHODS:
            raise ValueError(f"unknown training method {self.method!r}; expected one of {', '.join(METHODS)}")
        if self.backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {self.backbone!r}; expected one of {sorted(BACKBONES)}")
        for name in ("iterations", "batch_size", "image_size", "eval_every", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"config {name} must be >= 1, got {getattr(self, name)!r}")
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ValueError(f"config device must be 'cpu' or 'cuda[:N]', got {self.device!r}")
        if not (np.isfinite(self.contrast_weight) and self.contrast_weight >= 0):
            raise ValueError(f"config contrast_weight must be a finite number >= 0, got {self.contrast_weight!r}")
        if not 0.0 < self.contrast_eps <= 1.0:
            raise ValueError(f"config contrast_eps must be in (0, 1], got {self.contrast_eps!r}")
        self._check_dilations()
        self._check_recipe_options()

    def _check_dilations(self) -> None:
        """``dilations`` is a CNN keyword: four positive integers (a JSON list is kept as a tuple)."""
        if self.dilations is None:
            return
        if not self.backbone.startswith("cnn"):
            raise ValueError(f"config dilations {self.dilations!r} is a CNN keyword; backbone {self.backbone!r} "
                             "has none (set dilations null)")
        value = self.dilations
        if (not isinstance(value, (list, tuple)) or len(value) != 4
                or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in value)):
            raise ValueError(f"config dilations must be 4 positive integers (one per CNN stage), got {value!r}")
        object.__setattr__(self, "dilations", tuple(value))

    def _check_recipe_options(self) -> None:
        """The augmentation, stage-2 and selection keys (errors name the key and its value)."""
        for name in ("colour_augment", "flip_equivariance", "scale_equivariance", "erase_weight"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"config {name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.erase_start, int) and not isinstance(self.erase_start, bool) and self.erase_start >= 0):
            raise ValueError(f"config erase_start must be an integer >= 0, got {self.erase_start!r}")
        if not (isinstance(self.equivariance_scale, (int, float)) and 0.25 <= self.equivariance_scale < 1.0):
            raise ValueError(f"config equivariance_scale must be in [0.25, 1), got {self.equivariance_scale!r}")
        if not (isinstance(self.ema_decay, (int, float)) and 0.0 <= self.ema_decay < 1.0):
            raise ValueError(f"config ema_decay must be in [0, 1) (0: off), got {self.ema_decay!r}")
        if self.colour_augment > 1:
            raise ValueError(f"config colour_augment is a strength in [0, 1], got {self.colour_augment!r}")
        for name in ("hard_negatives", "onset_positives"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"config {name} must be true or false, got {getattr(self, name)!r}")
        if self.shared_pair_augment and not self.paired_batches:
            raise ValueError("config shared_pair_augment true needs paired_batches true: only a paired batch has twins")
        if self.colour_augment and self.paired_batches and not self.shared_pair_augment:
            raise ValueError(f"config colour_augment {self.colour_augment!r} draws once per pair: set "
                             "shared_pair_augment true (or paired_batches false)")
        if not (isinstance(self.par_colour_scale, (int, float)) and np.isfinite(self.par_colour_scale)
                and self.par_colour_scale > 0):
            raise ValueError(f"config par_colour_scale must be a finite number > 0, got {self.par_colour_scale!r}")
        if self.par_resolution not in (0.5, 1.0):
            raise ValueError(f"config par_resolution must be 0.5 or 1.0 (of the input), got {self.par_resolution!r}")
        if not 0.0 <= self.pseudo_low <= self.pseudo_high <= 1.0:
            raise ValueError(f"config needs 0 <= pseudo_low <= pseudo_high <= 1, got pseudo_low "
                             f"{self.pseudo_low!r} and pseudo_high {self.pseudo_high!r}")
        if not (isinstance(self.body_background, (int, float)) and not isinstance(self.body_background, bool)
                and np.isfinite(self.body_background) and self.body_background >= 0):
            raise ValueError(f"config body_background must be a finite number >= 0 (0: off), got "
                             f"{self.body_background!r}")
        if self.body_background and not self.roi:
            raise ValueError(f"config body_background {self.body_background!r} labels the source body in the ROI "
                             "crop: set roi true")
        choices = {"student_init": ("teacher", "scratch"), "decoder_stride": (2, 4), "select": SELECT_CHOICES}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"config {name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.teacher_checkpoint is not None and not (isinstance(self.teacher_checkpoint, str)
                                                        and self.teacher_checkpoint.strip()):
            raise ValueError(f"config teacher_checkpoint must be a path (a string), got {self.teacher_checkpoint!r}")

    @property
    def roi_spec(self) -> RoiSpec | None:
        return RoiSpec(margin=self.roi_margin) if self.roi else None

    @classmethod
    def _checked(cls, raw: Any, where: str) -> dict[str, Any]:
        """``raw`` if it is a flat JSON object of known keys (a shipped checkpoint's provenance keys dropped); the
        error names ``where``."""
        if not isinstance(raw, dict):
            raise ValueError(f"{where} must hold a JSON object, got {type(raw).__name__}")
        unknown = set(raw) - set(_FIELDS) - set(PROVENANCE_KEYS)
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}")
        _check_provenance(raw, where)
        return {k: v for k, v in raw.items() if k not in PROVENANCE_KEYS}

    @classmethod
    def from_dict(cls, raw: Any, where: str = "config") -> TrainConfig:
        """A config from a parsed JSON object (a dumped config: missing keys take the defaults, unknown ones are
        an error naming ``where``). A grouped object is read too, if it ``extends`` nothing."""
        if isinstance(raw, dict) and is_grouped(raw):
            if "extends" in raw:
                raise ValueError(f"{where}: \"extends\" names a file relative to a file: read it with "
                                 "TrainConfig.from_file")
            return cls(**_flatten(raw, where))
        return cls(**cls._checked(raw, where))

    @classmethod
    def from_file(cls, path: str | Path, **overrides: Any) -> TrainConfig:
        """A config file's values (flat, or grouped with its ``extends`` chain), with ``overrides`` that are not
        None on top (the CLI's flags)."""
        raw = read_config_file(path)
        raw.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**raw)


_FIELDS = tuple(f.name for f in dataclasses.fields(TrainConfig))
GROUP_OF: dict[str, str] = {key: group for group, keys in GROUPS.items() for key in keys}


def _check_groups() -> None:
    """Every field in exactly one group (or at the top): a mistake here is the code's, found on import."""
    listed = [k for keys in GROUPS.values() for k in keys] + list(TOP_LEVEL)
    twice = sorted({k for k in listed if listed.count(k) > 1})
    missing, unknown = sorted(set(_FIELDS) - set(listed)), sorted(set(listed) - set(_FIELDS))
    if twice or missing or unknown:
        raise AssertionError(f"config GROUPS: twice {twice}, in no group {missing}, not a field {unknown}")


_check_groups()


def _check_provenance(raw: dict, where: str) -> None:
    for key in PROVENANCE_KEYS:
        if key in raw:
            v = raw[key]
            ok = (isinstance(v, int) and not isinstance(v, bool) and v >= 0) if key == "recipe_seed" else (
                isinstance(v, str) and v.strip())
            if not ok:
                raise ValueError(f"{where}: {key} must be {'an integer >= 0' if key == 'recipe_seed' else 'a name'}"
                                 f", got {v!r}")


def is_grouped(raw: dict) -> bool:
    """A grouped config object: one that ``extends`` a file or has a group (any other is a flat dump)."""
    return "extends" in raw or any(k in GROUPS for k in raw)


def _flatten(raw: dict, where: str) -> dict[str, Any]:
    """A grouped object's settings as flat ``{field: value}`` (its ``extends`` not followed); errors name the key."""
    flat: dict[str, Any] = {}
    for key, value in raw.items():
        if key in FILE_KEYS:
            if not (isinstance(value, str) and value.strip()):
                raise ValueError(f"{where}: {key!r} must be a non-empty string, got {value!r}")
        elif key in TOP_LEVEL:
            flat[key] = value
        elif key in GROUP_OF:
            raise ValueError(f"{where}: key {key!r} belongs in group {GROUP_OF[key]!r}, not at the top level")
        elif key not in GROUPS:
            raise ValueError(f"{where}: unknown group {key!r}; expected one of {', '.join(GROUPS)} "
                             f"(or {', '.join(TOP_LEVEL + FILE_KEYS)})")
        elif not isinstance(value, dict):
            raise ValueError(f"{where}: group {key!r} must be a JSON object, got {type(value).__name__}")
        else:
            for name, v in value.items():
                if name not in GROUP_OF and name not in TOP_LEVEL:
                    raise ValueError(f"{where}: unknown key {name!r} in group {key!r}")
                if GROUP_OF.get(name) != key:
                    home = f"group {GROUP_OF[name]!r}" if name in GROUP_OF else "the top level"
                    raise ValueError(f"{where}: key {name!r} is in group {key!r} but belongs in {home}")
                flat[name] = v
    return flat


def read_config_file(path: str | Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A config file's settings as a flat ``{field: value}``: a flat file's keys, or a grouped file's over those of
    the file it ``extends`` (followed to the end of the chain). Errors are one line naming the file and the key."""
    path = Path(path)
    where = f"config file {str(path)!r}"
    raw = read_json_file(path, "config file")
    if not isinstance(raw, dict):
        raise ValueError(f"{where} must hold a JSON object, got {type(raw).__name__}")
    if not is_grouped(raw):
        return TrainConfig._checked(raw, where)
    own = _flatten(raw, where)
    if "extends" not in raw:
        return own
    me = path.resolve()
    parent = path.parent / raw["extends"]
    if parent.resolve() in (*_chain, me):
        cycle = " -> ".join(p.name for p in (*_chain, me, parent.resolve()))
        raise ValueError(f"{where}: \"extends\" {raw['extends']!r} makes a cycle ({cycle})")
    if not parent.is_file():
        raise ValueError(f"{where}: \"extends\" {raw['extends']!r}: no such file {str(parent)!r}")
    return {**read_config_file(parent, (*_chain, me)), **own}
