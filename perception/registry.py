"""Every perception model by key: the one place that names them.

One key per model, used everywhere: ``gym.make(..., perception=KEY)``, every command's ``--perception``,
``benchmarks.segmentation --methods``, ``benchmarks.pouring_success --methods``, the shipped checkpoint's file
name (``perception/checkpoints/KEY.pt``), its recipe (``perception/recipes/KEY.json``) and the tables' rows. Keys
follow timm's ``method-variant`` naming: ``pourit`` is the shipped PourIt! (the strongest recipe), ``pourit-mitb0``
the paper's one-stage recipe on MiT-B0, and so on. A key that was renamed fails with a one-line error naming its
replacement (:data:`RENAMED`).

A :class:`Model` is data only (method, backbone, checkpoint, recipe, label, the default tables it is a row of):
this module imports neither torch nor any perception code, so listing the models or asking for the flow baseline
never imports torch. :mod:`perception.factory` builds the segmenters and :mod:`perception.methods.loader` the
training methods. Adding a learned model is one method file in ``perception/methods/`` (if its training is new),
one entry in :data:`MODELS` and its checkpoint; the benchmarks' rows, the CLI's choices and the tests' tables
are derived from here.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import Any, Literal

CHECKPOINTS = Path(__file__).parent / "checkpoints"
RECIPES = Path(__file__).parent / "recipes"

Kind = Literal["learned", "segmenter", "builtin"]
Table = Literal["segmentation", "pouring"]


@dataclass(frozen=True)
class Model:
    """One perception model: what it is, where its code and weights are, and which default tables show it.

    * ``learned``: trained by a method of :data:`METHODS` (``method``) on ``backbone``; loaded from ``checkpoint``
      (a file in ``perception/checkpoints``, its training config beside it as ``.json``) by
      :class:`perception.segmenter.LearnedSegmenter`; reproduced by ``recipe`` (``pourit reproduce KEY``).
    * ``segmenter``: a segmenter class with no training (``entry_point``, ``"module:Class"``).
    * ``builtin``: made by the env itself (the ground-truth mask, the true distance, nothing).
    """

    label: str
    kind: Kind = "learned"
    method: str | None = None  # learned: a key of METHODS
    backbone: str | None = None  # learned: "cnn_s4" or "mit_b0"
    entry_point: str | None = None  # segmenter: "package.module:Class"
    tables: tuple[Table, ...] = ()  # the default tables this model is a row of
    reads_image: bool = True  # False: the env renders nothing for it
    # learned: the classifier's liquid probability at or below which a frame's map is zero, and where a reading's
    # score factor reaches 0 (0: no gate and no score factor; :class:`perception.segmenter.LearnedSegmenter`)
    gate: float = 0.5

    @property
    def learned(self) -> bool:
        return self.kind == "learned"

    def load(self) -> Any:
        """Import and return the segmenter class its entry point names."""
        if self.entry_point is None:
            raise ValueError(f"perception {self.label!r} has no entry point")
        return load_entry_point(self.entry_point)


def load_entry_point(entry_point: str) -> Any:
    """The object a ``"package.module:attribute"`` string names (imported now)."""
    module, sep, attr = entry_point.partition(":")
    if not sep or not module or not attr:
        raise ValueError(f"entry point {entry_point!r} must look like 'package.module:attribute'")
    try:
        obj = import_module(module)
        for part in attr.split("."):
            obj = getattr(obj, part)
        return obj
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"entry point {entry_point!r} does not resolve: {exc}") from exc


# Training methods (one stage of a recipe each), by the id a training config's "method" names: "module:Class" of a
# perception.methods.base.LearnedMethod subclass. A model's recipe chains them (PourIt!: pourit, then pourit_st).
METHODS: dict[str, str] = {
    "pourit": "perception.methods.pourit:PourIt",  # CAM + feature contrast (stage 1)
    "cam": "perception.methods.cam:PlainCam",  # CAM, no contrast (stage 1)
    "afa": "perception.methods.afa:Afa",  # PAR + learned affinity + random walk (MiT only)
    "supervised": "perception.methods.supervised:Supervised",  # reads the train masks: the upper bound
    "pourit_st": "perception.methods.self_training:PourItSelfTraining",  # stage 2 on a PourIt! teacher
    "cam_st": "perception.methods.self_training:CamSelfTraining",  # stage 2 on a CAM teacher
}

_SEG, _POUR = ("segmentation",), ("pouring",)
MODELS: dict[str, Model] = {
    # the recipe that works from scratch: a small CNN, then stage 2
    # read ungated: its classifier, trained on streams that enter the target, scores a stream that misses a
    # narrow one as dry (chosen on validation and narrow_validation, docs/perception.md)
    "pourit": Model("PourIt! (CNN: CAM + contrast, then stage 2)", method="pourit_st", backbone="cnn_s4",
                    tables=_SEG + _POUR, gate=0.0),
    "cam": Model("CAM + stage 2 (CNN)", method="cam_st", backbone="cnn_s4", tables=_SEG + _POUR),
    "supervised": Model("Fully supervised (CNN, upper bound)", method="supervised", backbone="cnn_s4",
                        tables=_SEG + _POUR),
    # the paper's recipe on MiT-B0, one stage (trained from scratch here)
    "pourit-mitb0": Model("PourIt! paper recipe (MiT-B0, one stage)", method="pourit", backbone="mit_b0",
                          tables=_SEG),
    "cam-mitb0": Model("Plain CAM (MiT-B0, one stage)", method="cam", backbone="mit_b0", tables=_SEG),
    "afa-mitb0": Model("AFA-style (MiT-B0: PAR + learned affinity)", method="afa", backbone="mit_b0",
                       tables=_SEG + _POUR),
    "supervised-mitb0": Model("Fully supervised (MiT-B0, upper bound)", method="supervised", backbone="mit_b0",
                              tables=_SEG),
    # no training
    "flow": Model("Optical flow (DIS)", kind="segmenter", entry_point="perception.flow:FlowSegmenter",
                  tables=_SEG + _POUR),
    "oracle": Model("Oracle masks (the simulator's ground truth)", kind="builtin", tables=_POUR),
    "true-distance": Model("True distance (no image: the control upper bound)", kind="builtin", tables=_POUR,
                           reads_image=False),
    "none": Model("None (no perception)", kind="builtin", reads_image=False),
}

# keys that named something else before the one-key-per-model rename (2026-12): each fails naming its replacement
RENAMED: dict[str, str] = {
    "pourit_st": "pourit", "cam_st": "cam", "supervised_cnn": "supervised", "afa": "afa-mitb0",
    "pourit_paper": "pourit-mitb0", "cam_mit": "cam-mitb0", "supervised_mit": "supervised-mitb0",
    "true_distance": "true-distance", "pose_only": "pose-only",
}

POURIT = "pourit"  # the shipped PourIt! the closed loop steers by


def check_key(name: str, known: dict | tuple | list, what: str = "perception") -> str:
    """``name`` if it is one of ``known``; else a ValueError naming a renamed key's replacement, or the choices."""
    if name in known:
        return name
    if name in RENAMED:
        raise ValueError(f"{what} {name!r} was renamed: use {RENAMED[name]!r}")
    raise ValueError(f"unknown {what} {name!r}; expected one of {', '.join(known)}")


def entry(name: str) -> Model:
    """The model called ``name`` (a ValueError naming the replacement of a renamed key)."""
    return MODELS[check_key(name, MODELS)]


def learned_models() -> tuple[str, ...]:
    """The learned models' keys, read from :data:`MODELS` now (so a registered model counts at once)."""
    return tuple(name for name, model in MODELS.items() if model.learned)


def models_in(table: Table) -> tuple[str, ...]:
    """The keys of the default rows of ``table``, in registry order."""
    return tuple(name for name, model in MODELS.items() if table in model.tables)


def shipped_checkpoint(name: str) -> Path:
    """Where the shipped checkpoint of learned model ``name`` is (or would be): ``perception/checkpoints/KEY.pt``."""
    return CHECKPOINTS / f"{name}.pt"


def recipe_path(name: str) -> Path:
    """The recipe that reproduces learned model ``name``: ``perception/recipes/KEY.json``."""
    return RECIPES / f"{name}.json"


def is_shipped(name: str) -> bool:
    """True for a model that needs no file, or whose checkpoint is in this checkout."""
    return not entry(name).learned or shipped_checkpoint(name).is_file()


# key -> label, for tables and --help
LABELS: dict[str, str] = {name: model.label for name, model in MODELS.items()}
