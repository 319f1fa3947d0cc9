"""Pose-guided region of interest: where in the image a pour's liquid can be.

A stream leaves the source's lip and falls towards the target's mouth, so the
robot, which already knows both containers' estimated poses and sizes (it
needs them to lift the mask to 3D), also knows where to look. The segmenters
run on a square crop around the two mouths, resized to the network's input:
at this scene's camera a stream is ~5 px wide in the 256² frame and the ROI is
~120 px wide, so a 128² input keeps the stream's native resolution at a
quarter of the full frame's compute, and the CAM grid covers 4× fewer pixels
per cell. This is a departure from the paper (which runs the classifier on
the whole frame); ``benchmarks/segmentation.py`` measures it against the
whole-frame model, and every metric is still computed on the full frame (the
crop's map is pasted back; outside the crop is background).

When the source is far from the target (a tap scene, or before the approach),
the box spans the target's mouth and a column of ``column_height`` above it,
where a free-falling stream into the target would be.

Coverage measured on the default dataset (estimated poses, margin 1 cm):
99.6 % of the ground-truth liquid pixels fall inside the box.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from perception.geometry.lifting import mouth_center

__all__ = ["RoiSpec", "Box", "liquid_roi", "crop_roi", "paste_roi"]


@dataclass(frozen=True)
class RoiSpec:
    margin: float = 0.01  # m added around both mouths
    below: float = 0.02  # m below the target's mouth (a stream hitting the rim splashes a little lower)
    near: float = 0.3  # m: a source mouth farther than this from the target mouth is not pouring into it
    column_height: float = 0.2  # m above the target mouth when the source is far
    min_side: int = 48  # px

    def __post_init__(self) -> None:
        for name in ("margin", "below", "near", "column_height"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"RoiSpec.{name} must be a finite length >= 0 m, got {v!r}")
        if self.min_side < 8:
            raise ValueError(f"RoiSpec.min_side must be >= 8 px, got {self.min_side!r}")


@dataclass(frozen=True)
class Box:
    """A square ``side``×``side`` pixel window with top-left corner (x0, y0), inside the image."""

    x0: int
    y0: int
    side: int

    def as_tuple(self) -> tuple[int, int, int]:
        return self.x0, self.y0, self.side


def estimate_field(estimate: Any, name: str) -> np.ndarray:
    """One field of a pose estimate (an object, or a manifest's dict) as a float array."""
    value = estimate[name] if isinstance(estimate, dict) else getattr(estimate, name)
    return np.asarray(value, dtype=float)


def _mouth(estimate: Any) -> tuple[np.ndarray, float]:
    """Centre of the estimated mouth (top of the box along the symmetry axis) and its radius."""
    height, diameter = estimate_field(estimate, "size")
    centre, rotation = estimate_field(estimate, "position"), estimate_field(estimate, "rotation")
    return mouth_center(centre, rotation, height), diameter / 2


def liquid_roi(
    K: np.ndarray,
    T_world_cam: np.ndarray,
    source: Any,
    target: Any,
    image_shape: tuple[int, int],
    spec: RoiSpec = RoiSpec(),
) -> Box:
    """The square box around both estimated mouths, projected with the camera, kept inside the image.

    ``source``/``target`` are pose estimates: objects or dicts with ``position`` (3,),
    ``rotation`` (3, 3, NOCS frame, column 1 = symmetry axis) and ``size`` (height,
    diameter) — the env's :class:`~pourit_gym.pose_stub.PoseEstimate` or the dataset
    manifest's ``pose_estimates`` entries.
    """
    K, T = np.asarray(K, float), np.asarray(T_world_cam, float)
    h, w = image_shape
    mt, rt = _mouth(target)
    ms, rs = _mouth(source)
    if not (np.all(np.isfinite(mt)) and np.all(np.isfinite(ms))):
        raise ValueError(f"pose estimates must be finite, got target mouth {mt} and source mouth {ms}")
    m = spec.margin
    corners = [(sx, sy) for sx in (-1, 1) for sy in (-1, 1)]
    pts = [mt + [sx * (rt + m), sy * (rt + m), dz] for sx, sy in corners for dz in (-spec.below, m)]
    if np.linalg.norm(ms - mt) < spec.near:
        pts += [ms + np.array([sx, sy, sz]) * (rs + m) for sx, sy in corners for sz in (-1, 1)]
    else:
        pts += [mt + [sx * (rt + m), sy * (rt + m), spec.column_height] for sx, sy in corners]
    pc = (np.asarray(pts) - T[:3, 3]) @ T[:3, :3]  # world -> camera (T maps camera to world)
    pc = pc[pc[:, 2] > 1e-3]
    if len(pc) == 0:
        return Box(0, 0, min(h, w))  # everything behind the camera: fall back to the whole frame
    uv = pc @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    lo, hi = uv.min(0), uv.max(0)
    side = int(np.clip(np.ceil(max(hi - lo)), spec.min_side, min(h, w)))
    cx, cy = (lo + hi) / 2
    x0 = int(np.clip(round(cx - side / 2), 0, w - side))
    y0 = int(np.clip(round(cy - side / 2), 0, h - side))
    return Box(x0, y0, side)


def crop_roi(image: np.ndarray, box: Box, size: int) -> np.ndarray:
    """The box's pixels resized to ``size``×``size`` (area filter when shrinking)."""
    x0, y0, s = box.as_tuple()
    if x0 < 0 or y0 < 0 or y0 + s > image.shape[0] or x0 + s > image.shape[1]:
        raise ValueError(f"box {box} is not inside the {image.shape[1]}x{image.shape[0]} image")
    patch = image[y0 : y0 + s, x0 : x0 + s]
    if s == size:
        return np.ascontiguousarray(patch)
    interp = cv2.INTER_AREA if s > size else cv2.INTER_LINEAR
    return cv2.resize(patch, (size, size), interpolation=interp)


def paste_roi(values: np.ndarray, box: Box, image_shape: tuple[int, int]) -> np.ndarray:
    """A crop's (size, size) map back in full-frame coordinates; zero outside the box."""
    x0, y0, s = box.as_tuple()
    out = np.zeros(image_shape, dtype=values.dtype)
    if values.shape[0] != s:
        values = cv2.resize(values, (s, s), interpolation=cv2.INTER_LINEAR)
    out[y0 : y0 + s, x0 : x0 + s] = values
    return out
