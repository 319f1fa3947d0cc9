"""Perception objects by name: what ``gym.make(..., perception=NAME)`` and the benchmarks build.

Learned perceptions load their shipped checkpoint (``perception/checkpoints/KEY.pt``) into a
:class:`~perception.segmenter.LearnedSegmenter`; the others are built from their entry point. Imports
happen on demand, so building the flow baseline never imports torch.
"""

from __future__ import annotations

from typing import Any

from perception.registry import entry as registry_entry
from perception.registry import shipped_checkpoint


def make_perception(name: str, **kwargs: Any) -> Any:
    """A fresh segmenter object for model ``name`` (a key of :data:`perception.registry.MODELS` that is learned or a
    segmenter; the builtins are the env's): a learned one loads its shipped checkpoint, gated at its entry's ``gate``
    unless ``kwargs`` says otherwise."""
    entry = registry_entry(name)
    if entry.kind == "builtin":
        raise ValueError(f"perception {name!r} is made by the env itself, not a segmenter: pass it to gym.make")
    if not entry.learned:
        return entry.load()(**kwargs)
    path = shipped_checkpoint(name)
    if not path.is_file():
        raise ValueError(
            f"checkpoint {str(path)!r} is missing: no trained {name!r} model ships in this checkout; "
            f"reproduce it with `pourit reproduce {name}` and pass LearnedSegmenter('runs/.../model.pt')"
        )
    from perception.segmenter import LearnedSegmenter  # torch only when a learned model is asked for

    return LearnedSegmenter(path, **{"gate": entry.gate, **kwargs})
