"""The estimated source body in the image: where the liquid a source *holds* shows, which is never a stream.

A positive frame differs from its empty twin in two places: the stream, and the liquid still in the tilted source.
An image-level label cannot tell them apart, so some stage-1 seeds put part of their CAM on the source's contents,
and stage 2 learns it from their pseudo labels (docs/experiments.md, "What separates a weak seed's stage 2").
The robot knows the source's estimated pose and size (the ROI and the 3D lifting use them), so it knows where the
source's body is in the image: stage 2 may label those pixels background (config ``body_background``).

The body is the estimated bounding cylinder (``size`` = height, diameter; axis = ``rotation[:, 1]``), its radius
scaled by ``radial_scale``, projected with the camera and filled as its convex hull (a cylinder's image is convex).
The ground-truth masks never put a stream pixel inside it at ``radial_scale`` 1.1 on the validation split (the
stream leaves at the lip and falls away from the body), measured with the pose stub's estimates.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from perception.geometry.roi import estimate_field

__all__ = ["source_body_mask"]

_AXIAL_SAMPLES, _RING_SAMPLES = 12, 24  # points along the axis and around each ring: the hull's vertices


def source_body_mask(K: np.ndarray, T_world_cam: np.ndarray, source: Any, image_shape: tuple[int, int],
                     radial_scale: float = 1.1) -> np.ndarray:
    """(H, W) bool: the pixels of the source's estimated body (a cylinder, its radius times ``radial_scale``).

    ``source`` is a pose estimate (object or dict with ``position``, ``rotation``, ``size``), as for
    :func:`perception.geometry.roi.liquid_roi`; ``T_world_cam`` maps camera to world. A body wholly behind the
    camera gives an empty mask.
    """
    if not (np.isfinite(radial_scale) and radial_scale > 0):
        raise ValueError(f"radial_scale must be a finite number > 0, got {radial_scale!r}")
    centre, rotation = estimate_field(source, "position"), estimate_field(source, "rotation")
    height, diameter = estimate_field(source, "size")
    if not (np.all(np.isfinite(centre)) and np.all(np.isfinite(rotation)) and height > 0 and diameter > 0):
        raise ValueError(f"the source estimate must be finite with a positive size, got position {centre}, "
                         f"size {[float(height), float(diameter)]}")
    axis, u, v = rotation[:, 1], rotation[:, 0], rotation[:, 2]
    along = np.linspace(-height / 2, height / 2, _AXIAL_SAMPLES)
    angle = np.linspace(0.0, 2 * np.pi, _RING_SAMPLES, endpoint=False)
    ring = (diameter / 2) * radial_scale * (np.cos(angle)[:, None] * u + np.sin(angle)[:, None] * v)  # (R, 3)
    points = (centre + along[:, None, None] * axis + ring[None]).reshape(-1, 3)
    T, K = np.asarray(T_world_cam, float), np.asarray(K, float)
    in_cam = (points - T[:3, 3]) @ T[:3, :3]  # world -> camera
    in_cam = in_cam[in_cam[:, 2] > 1e-3]
    mask = np.zeros(image_shape, np.uint8)
    if len(in_cam):
        uv = in_cam @ K.T
        uv = uv[:, :2] / uv[:, 2:]
        hull = cv2.convexHull(np.clip(uv, -1e4, 1e4).astype(np.float32))
        cv2.fillConvexPoly(mask, np.round(hull).astype(np.int32), 1)
    return mask.astype(bool)
