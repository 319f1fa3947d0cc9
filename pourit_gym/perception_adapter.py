"""The env's perception: from a camera frame to the mask and the perceived liquid distance.

``PourEnv(perception=...)`` accepts a name or an object; :func:`make_perception_adapter`
turns either into one of four adapters with the same two methods
(``reset()``, ``perceive(context)``; a :class:`PerceptionContext` renders the frame
only when asked):

* :class:`NoPerception` (``"none"``): nothing is rendered for perception, and the
  observation's ``liquid_distance`` stays invalid;
* :class:`TrueDistancePerception` (``"true-distance"``): no image at all — the
  true particles' crossing of the mouth height, from the estimated mouth centre, with
  confidence 1: the control upper bound, perception-free;
* :class:`OraclePerception` (``"oracle"``): the simulator's ground-truth liquid mask;
* :class:`ModelPerception`: a segmenter object — a shipped one by its key in
  :data:`perception.registry.MODELS` (``"pourit"``, ``"flow"``, …: every key that is not one of
  the three above) or the user's own, with ``predict(rgb)`` returning a mask — boolean, or
  numbers all 0 or 1; a probability or NaN map is an error, not a mask — (or something
  with ``.mask``); if it also has ``predict_with_poses(rgb, K, T_world_cam, source,
  target)``, that is called with the camera and the estimated container poses.

Whatever makes the mask, the distance comes from it by one path
(:func:`pourit_gym.liquid_distance.perceived_distance`: mask pixels inside the source's estimated body are
not a stream), and so does the reading's
confidence (:mod:`perception.geometry.confidence`: support at the mouth height, smoothness,
a start at the source's lip, extent; for a segmenter with a classifier, its score above the segmenter's ``gate``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from perception.factory import make_perception
from perception.geometry.confidence import ReadingCalibration, reading_calibration, reading_confidence
from perception.geometry.lifting import liquid_to_target_distance
from perception.registry import MODELS, check_key

from .camera import Camera
from .liquid_distance import estimated_mouth_center, mask_from_prediction, perceived_distance
from .pose_stub import PoseEstimate
from .renderer import Frame

PERCEPTION_NAMES: tuple[str, ...] = tuple(MODELS)  # every key the env takes by name


@dataclass
class PerceptionContext:
    """What a perception may look at this step; the frame is rendered only if it is asked for."""

    render: Callable[[], Frame]
    camera: Camera
    source: PoseEstimate  # the pose stub's estimates
    target: PoseEstimate
    true_particles: Callable[[], np.ndarray]  # (N, 3) flying liquid: for the perception-free upper bound only
    true_mouth: Callable[[], np.ndarray]  # (3,); both asked for only by the perception that needs them
    # the frame's ground-truth stream mask alone, without the image (the oracle's); None: ``render().liquid_mask``
    render_liquid_mask: Callable[[], np.ndarray] | None = None


@dataclass
class Perceived:
    """What the perception saw at the last step: the mask it used, the segmenter's raw output (None for the
    oracle) and the distance computed from the mask — for the observation, visualisation and debugging."""

    mask: np.ndarray
    prediction: Any
    offset: np.ndarray  # (2,) horizontal offset (m) from the estimated target mouth; NaN when not valid
    valid: bool
    confidence: float = 0.0  # in [0, 1]; 0 when not valid


class NoPerception:
    """No perception: the env renders nothing for it and ``liquid_distance`` is always invalid."""

    name = "none"

    def reset(self) -> None:
        pass

    def perceive(self, context: PerceptionContext) -> None:
        return None


class TrueDistancePerception:
    """The true particles' crossing, from the estimated mouth (``info["true_distance"]`` is from the true one):
    no image, confidence 1."""

    name = "true-distance"

    def reset(self) -> None:
        pass

    def perceive(self, context: PerceptionContext) -> Perceived:
        # the true crossing, from the estimated mouth (as every reading is): a servo adding it to its estimate of
        # the mouth gets the true crossing back
        # every particle is exact, so two suffice (a thin probe stream has only a handful in the air)
        offset, valid = liquid_to_target_distance(context.true_particles(), estimated_mouth_center(context.target),
                                                  min_points=2)
        return Perceived(np.zeros((context.camera.height, context.camera.width), bool), None,
                         np.asarray(offset, dtype=np.float64), bool(valid), 1.0 if valid else 0.0)


class _MaskPerception:
    calibration: ReadingCalibration = reading_calibration
    gate: float | None = None  # the segmenter's classifier gate, the score factor's floor (None: the calibration's)

    def reset(self) -> None:
        self._previous: np.ndarray | None = None  # the last step's valid offset (temporal consistency)

    def mask(self, frame: Frame, camera: Camera, source: PoseEstimate, target: PoseEstimate
             ) -> tuple[np.ndarray, Any]:
        raise NotImplementedError

    def mask_of(self, context: PerceptionContext) -> tuple[np.ndarray, Any]:
        """The mask (and the segmenter's raw output) of this step's frame."""
        return self.mask(context.render(), context.camera, context.source, context.target)

    def perceive(self, context: PerceptionContext) -> Perceived:
        camera, source, target = context.camera, context.source, context.target
        mask, prediction = self.mask_of(context)
        offset, valid, stream = perceived_distance(mask, camera, source, target)
        confidence = 0.0
        if valid:
            confidence = reading_confidence(stream, estimated_mouth_center(target), estimated_mouth_center(source))
            score = getattr(prediction, "score", None)
            confidence *= self.calibration.score_factor(None if score is None else float(score), self.gate)
            confidence *= self.calibration.temporal_factor(offset, getattr(self, "_previous", None))
        self._previous = np.asarray(offset, dtype=np.float64) if valid else None
        return Perceived(mask, prediction, np.asarray(offset, dtype=np.float64), bool(valid), confidence)


class OraclePerception(_MaskPerception):
    """The simulator's ground-truth mask of the liquid in flight (the upper bound of any segmenter)."""

    name = "oracle"

    def mask(self, frame, camera, source, target):
        return frame.liquid_mask, None

    def mask_of(self, context: PerceptionContext) -> tuple[np.ndarray, None]:
        """The ground truth needs no image: the mask alone is rendered when the context can."""
        if context.render_liquid_mask is None:
            return super().mask_of(context)
        return context.render_liquid_mask(), None


class ModelPerception(_MaskPerception):
    """A segmenter object: ``predict(rgb)``, or ``predict_with_poses(...)`` when it has one."""

    def __init__(self, model: Any, name: str | None = None) -> None:
        if not callable(getattr(model, "predict", None)):
            raise ValueError(f"perception object {model!r} has no predict(rgb) method")
        self.model = model
        self.name = name or type(model).__name__
        gate = getattr(model, "gate", None)  # a LearnedSegmenter's: its score factor's floor
        self.gate = float(gate) if isinstance(gate, (int, float)) and not isinstance(gate, bool) else None

    def reset(self) -> None:
        super().reset()
        if callable(getattr(self.model, "reset", None)):
            self.model.reset()  # stateful perception (e.g. optical flow's previous frame)

    def mask(self, frame, camera, source, target):
        with_poses = getattr(self.model, "predict_with_poses", None)
        if with_poses is not None:  # models that use the estimated poses (e.g. to crop their ROI)
            prediction = with_poses(frame.rgb, camera.K, camera.T_world_cam, source, target)
        else:
            prediction = self.model.predict(frame.rgb)
        return mask_from_prediction(prediction, frame.liquid_mask.shape), prediction


Adapter = NoPerception | TrueDistancePerception | OraclePerception | ModelPerception


def make_perception_adapter(perception: Any) -> Adapter:
    """A name from :data:`PERCEPTION_NAMES` or an object with ``predict(rgb)``."""
    if isinstance(perception, str):
        try:
            check_key(perception, PERCEPTION_NAMES)
        except ValueError as exc:
            raise ValueError(f"{exc} (or an object with a predict(rgb) method)") from None
        if perception == "none":
            return NoPerception()
        if perception == "oracle":
            return OraclePerception()
        if perception == "true-distance":
            return TrueDistancePerception()
        return ModelPerception(_model(perception), perception)  # torch only for a learned model
    return ModelPerception(perception)


_shared_models: dict[str, Any] | None = None  # while share_models() is on: the models envs take by key


@contextlib.contextmanager
def share_models(models: dict[str, Any]) -> Iterator[dict[str, Any]]:
    """Envs made in the block with a model by name (``"pourit"``, ``"flow"``, …) take it from ``models``, which
    gets any model not in it yet, loaded once: one copy of each model for many envs, as an evaluation worker
    running a table's cells wants (:class:`policies.evaluate.WorkerCache`). The envs then share the model object,
    so they must not step episodes at the same time (every ``reset`` resets its state); by default (outside the
    block) each env loads its own."""
    global _shared_models
    previous, _shared_models = _shared_models, models
    try:
        yield models
    finally:
        _shared_models = previous


def _model(name: str) -> Any:
    """The model of key ``name``: from the models :func:`share_models` shares, else a fresh one."""
    if _shared_models is None:
        return make_perception(name)
    if name not in _shared_models:
        _shared_models[name] = make_perception(name)
    return _shared_models[name]
