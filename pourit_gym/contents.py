"""The liquid a container holds, drawn inside it: its level follows the unit counts, its surface stays level.

A full and an empty source must not look alike (the paper's transparent containers show their contents). The
held liquid is the part of the container's interior below a horizontal free surface: the interior is sampled
once per container on a grid (:func:`pourit_gym.containers.interior_points`, as the pour table is), and each
frame keeps the ``volume / cell`` grid points lowest in the world — whatever the tilt, that is the region a
level surface bounds. Those points are projected and z-buffered against the scene's depth, so the contents show
through glass walls and, in an opaque container, only through the mouth. The top layer of points is the free
surface (drawn lighter: its reflection). Contents are *not* liquid in flight: they have their own label in
:class:`pourit_gym.renderer.Frame` and never enter the stream's mask or the distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import Camera
from .compositing import padded_box, paste, refract
from .containers import interior_points
from .scene_config import ContainerSpec, LiquidSpec

CONTENTS_NONE, CONTENTS_SOURCE, CONTENTS_TARGET = 0, 1, 2  # Frame.contents labels
RESOLUTION = 0.003  # m between sample points: about 1.5 px at the camera's distance, closed into a solid region
SURFACE_BAND = 1.5  # grid cells below the free surface drawn as the surface
_KERNEL = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class ContentsShape:
    """A container's interior as grid points in its body frame, and the volume each stands for."""

    points: np.ndarray  # (N, 3)
    cell: float  # m^3 per point

    @classmethod
    def of(cls, spec: ContainerSpec, z_offset: float, resolution: float = RESOLUTION) -> ContentsShape:
        """``z_offset``: where the container's bottom is in its body frame (a source's frame is centred)."""
        pts, cell = interior_points(spec, resolution)
        return cls(pts + np.array([0.0, 0.0, z_offset]), cell)


@dataclass(frozen=True)
class HeldLiquid:
    """The liquid in one container at one instant: the shape, the container's pose and the volume in it."""

    shape: ContentsShape
    position: np.ndarray
    rotation: np.ndarray
    volume: float  # m^3
    label: int  # CONTENTS_SOURCE or CONTENTS_TARGET

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """World points of the liquid (M, 3) and which of them lie on the free surface (M,) bool."""
        n = self.shape.points.shape[0]
        k = min(int(round(self.volume / self.shape.cell)), n)
        if k <= 0:  # an empty container (the empty twin, a tap scene's source): nothing to transform
            return np.zeros((0, 3)), np.zeros(0, bool)
        world = self.position + self.shape.points @ self.rotation.T
        height = world[:, 2]
        level = np.partition(height, k - 1)[k - 1] if k < n else float(height.max())
        inside = height <= level
        band = SURFACE_BAND * RESOLUTION
        return world[inside], height[inside] > level - band


@dataclass(frozen=True)
class ContentsLayer:
    """One container's contents as the camera sees them, in the frame's pixels."""

    coverage: np.ndarray  # (H, W) float in [0, 1], occluded by the scene
    surface: np.ndarray  # (H, W) float in [0, 1]: the free surface's share
    depth: np.ndarray  # (H, W) float32: nearest liquid depth, inf where none


def _splat(camera: Camera, points: np.ndarray, surface: np.ndarray,
           shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel nearest depth of ``points`` (inf where none), and which pixels a ``surface`` point falls in:
    one projection for both."""
    h, w = shape
    uv, z = camera.project(points)
    u = np.rint(uv[:, 0])
    v = np.rint(uv[:, 1])
    ok = (z > camera.near) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    idx = v[ok].astype(np.int64) * w + u[ok].astype(np.int64)
    depth = np.full(h * w, np.inf, np.float32)
    np.minimum.at(depth, idx, z[ok].astype(np.float32))
    top = np.zeros(h * w, bool)
    top[idx[surface[ok]]] = True
    return depth.reshape(h, w), top.reshape(h, w)


def draw_contents(camera: Camera, scene_depth: np.ndarray, held: HeldLiquid) -> ContentsLayer | None:
    """Rasterise ``held`` against ``scene_depth`` (the scene without glass); None if none of it is in view."""
    points, surface = held.points()
    if points.shape[0] == 0:
        return None
    raw, top = _splat(camera, points, surface, scene_depth.shape)
    hit = np.isfinite(raw)
    if not hit.any():
        return None
    # the grid's projection leaves pin-holes: close them, filling their depth from the nearest neighbours
    solid = cv2.morphologyEx(hit.astype(np.uint8), cv2.MORPH_CLOSE, _KERNEL).astype(bool)
    depth = np.where(hit, raw, cv2.erode(np.where(hit, raw, np.float32(1e3)), _KERNEL))
    depth = np.where(solid, depth, np.inf).astype(np.float32)
    visible = solid & (depth < scene_depth + 0.002)
    if not visible.any():
        return None
    top = cv2.dilate(top.astype(np.uint8), _KERNEL).astype(bool) & visible
    coverage = cv2.GaussianBlur(visible.astype(np.float32), (3, 3), 0.6)
    return ContentsLayer(coverage, cv2.GaussianBlur(top.astype(np.float32), (3, 3), 0.8), depth)


def bulk_opacity(liquid: LiquidSpec) -> float:
    """Opacity of a container's worth of ``liquid``: centimetres of it absorb more than a stream's millimetres."""
    return 1.0 - (1.0 - liquid.opacity) ** 3


def composite_contents(rgb: np.ndarray, layer: ContentsLayer, liquid: LiquidSpec) -> np.ndarray:
    """Blend the contents over ``rgb``: the liquid column refracts what is behind it like a lens, tints it by the
    liquid's colour, covers it by the bulk opacity, and its free surface reflects light."""
    box = padded_box(layer.coverage > 0, pad=4)
    if box is None:
        return rgb
    img = rgb[box].astype(np.float32) / 255.0
    alpha = layer.coverage[box]
    top = layer.surface[box][..., None]
    behind = refract(img, cv2.GaussianBlur(alpha, (0, 0), 2.0), 2.0 * liquid.refraction)
    color = np.asarray(liquid.color, np.float32)
    op = bulk_opacity(liquid)
    transmitted = behind * (0.5 + 0.5 * color) * 0.94
    body = color * 0.8
    liquid_rgb = (1.0 - op) * transmitted + op * body
    liquid_rgb = liquid_rgb * (1.0 - 0.35 * top) + top * (0.35 * (0.55 + 0.45 * color))  # reflecting surface
    return paste(rgb, box, img * (1.0 - alpha[..., None]) + liquid_rgb * alpha[..., None])
