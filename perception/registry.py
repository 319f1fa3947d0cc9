"""Perception modules by name: what ``gym.make(..., perception=NAME)`` and the benchmarks load.

Imports happen on demand, so asking for the flow baseline never imports torch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

# name -> label for tables
PERCEPTIONS: dict[str, str] = {
    "pourit": "PourIt! (CAM + feature contrast)",
    "cam": "CAM (no contrast)",
    "afa": "AFA-style (PAR + learned affinity)",
    "supervised": "Fully supervised (upper bound)",
    "flow": "Optical flow (DIS)",
}
CHECKPOINTS = Path(__file__).parent / "checkpoints"
# the learned ones and their shipped checkpoints (each with its training config beside it as .json)
SHIPPED: dict[str, Path] = {name: CHECKPOINTS / f"{name}_b0.pt" for name in ("pourit", "cam", "afa", "supervised")}


def make_perception(name: str, **kwargs: Any) -> Any:
    """A fresh segmenter object for ``name`` (see :data:`PERCEPTIONS`)."""
    if name not in PERCEPTIONS:
        raise ValueError(f"unknown perception {name!r}; expected one of {sorted(PERCEPTIONS)}")
    if name == "flow":
        from perception.flow import FlowSegmenter

        return FlowSegmenter(**kwargs)
    from perception.segmenter import PourItSegmenter  # torch only when a learned model is asked for

    return PourItSegmenter.shipped(name, **kwargs)
