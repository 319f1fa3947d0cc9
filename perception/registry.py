"""Perception modules by name: the one place that names them (``gym.make(..., perception=NAME)``, the benchmarks,
``pourit train --method NAME``).

One line per perception, with a Gymnasium-style entry point (``"module:attribute"``) that is imported only when
asked for, so this module imports neither torch nor any perception code: asking for the flow baseline never imports
torch. It is data only: :mod:`perception.factory` builds the segmenters and :mod:`perception.methods.loader`
the method objects, so that nothing here imports what it names. A learned entry points at its method class (a
:class:`perception.methods.base.LearnedMethod`); adding a learned method is one file in ``perception/methods/``
plus one line in :data:`REGISTRY`.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class PerceptionEntry:
    """A perception's table label and where its code lives.

    ``learned`` entries point at a method class (trained by ``pourit train``, loaded from a checkpoint by
    :class:`perception.segmenter.LearnedSegmenter`); the others at a segmenter class built with keyword arguments.
    A learned name is a method *and* its shipped checkpoint (``checkpoint``, a file in ``perception/checkpoints``);
    the training config beside it says the backbone, so two names may share a method class (the supervised upper
    bound on MiT-B0 and on the CNN).
    """

    label: str
    entry_point: str  # "package.module:Attribute"
    learned: bool = True
    checkpoint: str | None = None  # default: NAME_b0.pt

    def load(self) -> Any:
        """Import and return the object the entry point names."""
        module, sep, attr = self.entry_point.partition(":")
        if not sep or not module or not attr:
            raise ValueError(f"entry point {self.entry_point!r} must look like 'package.module:Attribute'")
        try:
            return getattr(import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"entry point {self.entry_point!r} does not resolve: {exc}") from exc


REGISTRY: dict[str, PerceptionEntry] = {
    "pourit": PerceptionEntry("PourIt! (CAM + feature contrast)", "perception.methods.pourit:PourIt"),
    "cam": PerceptionEntry("CAM (no contrast)", "perception.methods.cam:PlainCam"),
    "afa": PerceptionEntry("AFA-style (PAR + learned affinity)", "perception.methods.afa:Afa"),
    "supervised": PerceptionEntry("Fully supervised (upper bound)", "perception.methods.supervised:Supervised"),
    "pourit_st": PerceptionEntry("PourIt! + stage 2 (self-training)",
                                 "perception.methods.self_training:PourItSelfTraining", checkpoint="pourit_st_cnn.pt"),
    "cam_st": PerceptionEntry("CAM + stage 2 (self-training)", "perception.methods.self_training:CamSelfTraining",
                              checkpoint="cam_st_cnn.pt"),
    "supervised_cnn": PerceptionEntry("Fully supervised on the CNN (upper bound)",
                                      "perception.methods.supervised:Supervised", checkpoint="supervised_cnn.pt"),
    "flow": PerceptionEntry("Optical flow (DIS)", "perception.flow:FlowSegmenter", learned=False),
}

CHECKPOINTS = Path(__file__).parent / "checkpoints"
# The PourIt! to steer by: CAM + feature contrast on the CNN, then stage 2. "pourit" stays the paper's recipe
# (MiT-B0, CAM + L_pos + L_neg, no second stage), the row that shows what the paper's method does here.
POURIT = "pourit_st"


def learned_methods() -> tuple[str, ...]:
    """The learned perceptions' names, read from :data:`REGISTRY` now (so a registered method counts at once)."""
    return tuple(name for name, entry in REGISTRY.items() if entry.learned)


# name -> label for tables
PERCEPTIONS: dict[str, str] = {name: entry.label for name, entry in REGISTRY.items()}
LEARNED_METHODS: tuple[str, ...] = learned_methods()
# the learned ones' shipped checkpoints (each with its training config beside it as .json)
SHIPPED: dict[str, Path] = {name: CHECKPOINTS / (REGISTRY[name].checkpoint or f"{name}_b0.pt")
                            for name in LEARNED_METHODS}


def entry(name: str) -> PerceptionEntry:
    if name not in REGISTRY:
        raise ValueError(f"unknown perception {name!r}; expected one of {sorted(REGISTRY)}")
    return REGISTRY[name]


def shipped_checkpoint(name: str) -> Path:
    """Where the shipped checkpoint of learned perception ``name`` is (or would be)."""
    return SHIPPED.get(name, CHECKPOINTS / f"{name}_b0.pt")
