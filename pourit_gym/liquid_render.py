"""Draws the flying liquid over a TinyRenderer frame, and its ground-truth mask.

Why not sphere bodies in PyBullet: TinyRenderer's cost grows with the number of
meshes, and it cannot make anything transparent. Here the stream is drawn from
the particles' projections: consecutive units of the stream are joined by
segments as wide as the stream, occluded per pixel against the scene's depth
buffer. Transparency is a compositing step: the background behind the stream is
displaced (the stream acts as a cylindrical lens), tinted by the liquid colour,
and mixed with the liquid's own colour by its opacity, with a specular streak.
Clear water is therefore visible only as distortion and highlights — the
non-salient case the paper is about.

The mask holds only liquid in flight (units inside the target are retired), i.e.
liquid outside both containers; what the containers hold is drawn by
:mod:`pourit_gym.contents` and labelled apart.
"""

from __future__ import annotations

import cv2
import numpy as np

from .camera import Camera
from .compositing import padded_box, paste, refract
from .scene_config import LiquidSpec

MAX_GAP = 0.03  # m: consecutive units farther apart are drawn as separate drops


def rasterise_stream(
    camera: Camera,
    shape: tuple[int, int],
    positions: np.ndarray,
    radii: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The stream's anti-aliased coverage (H, W) uint8 0-255 and its nearest depth (H, W) float32 (inf: none),
    before occlusion by the scene."""
    h, w = shape
    coverage = np.zeros((h, w), np.uint8)
    depth = np.full((h, w), np.inf, np.float32)
    if positions.shape[0] == 0:
        return coverage, depth
    uv, z = camera.project(positions)
    ok = z > camera.near
    width = np.where(ok, 2.0 * radii * camera.focal / np.where(ok, z, 1.0), 0.0)
    gaps = np.linalg.norm(positions[1:] - positions[:-1], axis=1)
    joined = (gaps < MAX_GAP) & ok[1:] & ok[:-1]
    order = np.argsort(-z)  # far to near: nearer liquid overwrites the depth canvas
    shift = 4
    scale = 1 << shift
    pts = np.round(np.nan_to_num(uv) * scale).astype(np.int64)
    pts = np.clip(pts, -(1 << 20), 1 << 20)
    for i in order:
        if not ok[i]:
            continue
        thick = max(1, int(round(width[i])))
        a = (int(pts[i, 0]), int(pts[i, 1]))
        b = (int(pts[i + 1, 0]), int(pts[i + 1, 1])) if i < len(joined) and joined[i] else a
        cv2.line(coverage, a, b, 255, thick, cv2.LINE_AA, shift)
        cv2.line(depth, a, b, float(z[i]), thick, cv2.LINE_8, shift)
    return coverage, depth


def occlude_stream(coverage: np.ndarray, depth: np.ndarray, scene_depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coverage in [0,1] where the stream is in front of ``scene_depth``, and the visible-liquid bool mask."""
    visible = depth < scene_depth + 0.003
    cov = coverage.astype(np.float32) / 255.0 * visible
    return cov, (cov >= 0.5)


def draw_stream(
    camera: Camera,
    scene_depth: np.ndarray,
    positions: np.ndarray,
    radii: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Coverage in [0,1] (anti-aliased, occluded) and the visible-liquid bool mask."""
    coverage, depth = rasterise_stream(camera, scene_depth.shape, positions, radii)
    return occlude_stream(coverage, depth, scene_depth)


def composite_liquid(rgb: np.ndarray, coverage: np.ndarray, liquid: LiquidSpec) -> np.ndarray:
    """Blend a liquid of ``liquid``'s colour/opacity over ``rgb`` where ``coverage`` > 0."""
    box = padded_box(coverage > 0, pad=6)
    if box is None:
        return rgb
    img = rgb[box].astype(np.float32) / 255.0
    alpha = coverage[box]
    thick = cv2.GaussianBlur(alpha, (5, 5), 1.2)
    behind = refract(img, thick, liquid.refraction)
    color = np.asarray(liquid.color, np.float32)
    transmitted = behind * (0.55 + 0.45 * color) * 0.97
    body = color * (0.7 + 0.35 * thick[..., None])
    op = liquid.opacity
    fresnel = (1.0 - thick)[..., None] * alpha[..., None] * 0.18 * (1.0 - op)
    highlight = (np.clip((thick - 0.85) / 0.15, 0, 1) * (0.12 + 0.08 * op))[..., None]
    liquid_rgb = (1.0 - op) * transmitted + op * body - fresnel + highlight
    return paste(rgb, box, img * (1.0 - alpha[..., None]) + liquid_rgb * alpha[..., None])
