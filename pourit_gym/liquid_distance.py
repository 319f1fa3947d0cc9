"""The one path from a liquid mask to the env's ``liquid_distance`` observation.

Whatever produces the mask — the simulator's ground truth (``"oracle"``), a learned segmenter, a user's model —
the mask's pixels inside the *estimated* source's body are dropped (liquid the source still holds, seen through a
glass wall: not a stream), the rest is skeletonised, lifted to 3D on the stream plane of the estimated source pose
(paper Sec. 3.5; docs/perception.md), and reduced to the horizontal offset of the stream from the *estimated*
target mouth (:func:`perception.geometry.lifting.liquid_to_target_distance`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from perception.geometry.body import source_body_mask
from perception.geometry.lifting import camera_to_world, lift_mask, liquid_to_target_distance, mouth_center

from .camera import Camera
from .pose_stub import PoseEstimate


# A glass source's liquid seen through its wall is a mask's commonest false stream before the onset (a pixel-level
# classifier cannot tell it from a stream in front of the glass). The pose stub sees such a source too small (size
# ratio 0.85 on average): the body test widens the estimated diameter by about 1 / 0.85.
SOURCE_BODY_SCALE = 1.2


def mask_from_prediction(pred: Any, shape: tuple[int, int]) -> np.ndarray:
    """The boolean mask in a segmenter's prediction: a mask, or anything with a ``mask`` attribute or key.

    A mask is boolean, or numbers that are all 0 or 1. Anything else raises, naming what came: cast as it is,
    a probability map or a NaN-filled one would be liquid everywhere it is not exactly 0 (threshold a score map
    yourself, e.g. ``prob >= 0.5``).
    """
    if isinstance(pred, dict):
        if "mask" not in pred:
            raise ValueError(f"segmenter returned a dict without a 'mask' key: keys {sorted(pred)}")
        pred = pred["mask"]
    elif not isinstance(pred, np.ndarray) and hasattr(pred, "mask"):
        pred = pred.mask
    mask = np.asarray(pred)
    if mask.shape != shape:
        raise ValueError(f"segmenter mask has shape {mask.shape}, expected {shape}")
    if mask.dtype == bool:
        return mask
    if not (np.issubdtype(mask.dtype, np.integer) or np.issubdtype(mask.dtype, np.floating)):
        raise ValueError(f"segmenter mask of shape {mask.shape} has dtype {mask.dtype}: expected bool or 0/1 numbers")
    binary = (mask == 0) | (mask == 1)
    if not binary.all():
        bad = mask[~binary].flat[0].item()
        raise ValueError(
            f"segmenter mask of shape {mask.shape} and dtype {mask.dtype} is not binary: it holds {bad!r} "
            f"({int((~binary).sum())} pixels neither 0 nor 1); return a bool mask, e.g. prob >= 0.5"
        )
    return mask.astype(bool)


def estimated_mouth_center(estimate: PoseEstimate) -> np.ndarray:
    """The mouth centre of an estimated container (its box's top along its symmetry axis)."""
    return mouth_center(estimate.position, estimate.rotation, estimate.size[0])


def lift_stream(
    mask: np.ndarray, camera: Camera, source: PoseEstimate, body_scale: float | None = None
) -> np.ndarray:
    """Mask -> 3D stream points in the world frame, on the estimated source's stream plane.

    Mask pixels inside the estimated source's body (:func:`perception.geometry.body.source_body_mask`, its radius
    times ``body_scale``; default :data:`SOURCE_BODY_SCALE`) are liquid the source still holds, seen through its
    wall, and are not lifted; ``body_scale=0`` lifts every pixel."""
    body_scale = SOURCE_BODY_SCALE if body_scale is None else body_scale
    if not (np.isfinite(body_scale) and body_scale >= 0):
        raise ValueError(f"body_scale must be a finite number >= 0 (0: no body test), got {body_scale!r}")
    if body_scale and np.any(mask):
        mask = np.asarray(mask, bool) & ~source_body_mask(camera.K, camera.T_world_cam, source, np.shape(mask),
                                                          radial_scale=body_scale)
    R_cw = camera.rotation.T
    R_cam = R_cw @ source.rotation
    t_cam = R_cw @ (source.position - camera.eye)
    g = camera.gravity_cam
    tilt_axis = R_cam[:, 2]
    if np.linalg.norm(tilt_axis - (tilt_axis @ g) * g) < 1e-3:
        return np.zeros((0, 3))  # tilt axis along gravity: no stream plane (and no pour)
    pts = lift_mask(mask, camera.K, R_cam, t_cam, g)
    return camera_to_world(pts, camera.T_world_cam)


def perceived_distance(
    mask: np.ndarray, camera: Camera, source: PoseEstimate, target: PoseEstimate, body_scale: float | None = None
) -> tuple[np.ndarray, bool, np.ndarray]:
    """(offset (2,), valid, stream points) from a mask and the estimated poses (``body_scale``: :func:`lift_stream`)."""
    stream = lift_stream(mask, camera, source, body_scale)
    offset, valid = liquid_to_target_distance(stream, estimated_mouth_center(target))
    return offset, valid, stream


class PlanarOffset:
    """A horizontal (dx, dy) offset in metres that may be undefined (NaN, NaN).

    It behaves like a length-2 array (``np.asarray``, indexing, arithmetic with
    arrays) but compares NaN as equal to NaN, so two identical episodes give
    equal ``info`` dicts even when no stream exists (Gymnasium's determinism
    check compares infos with ``==``).
    """

    __slots__ = ("_xy",)

    def __init__(self, xy: np.ndarray) -> None:
        self._xy = np.asarray(xy, dtype=np.float64).reshape(2).copy()
        self._xy.flags.writeable = False

    @property
    def valid(self) -> bool:
        return bool(np.all(np.isfinite(self._xy)))

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        return self._xy.astype(dtype) if dtype is not None else self._xy.copy()

    def __getitem__(self, i):
        return self._xy[i]

    def __len__(self) -> int:
        return 2

    def __iter__(self):
        return iter(self._xy.tolist())

    @property
    def shape(self) -> tuple[int]:
        return (2,)

    def __eq__(self, other: object) -> bool:
        other_xy = np.asarray(other, dtype=np.float64) if not isinstance(other, PlanarOffset) else other._xy
        return other_xy.shape == (2,) and bool(np.array_equal(self._xy, other_xy, equal_nan=True))

    def __hash__(self) -> int:
        return hash(tuple(np.nan_to_num(self._xy, nan=np.inf).tolist()))

    def __repr__(self) -> str:
        return f"PlanarOffset(dx={self._xy[0]:.4f}, dy={self._xy[1]:.4f})"
