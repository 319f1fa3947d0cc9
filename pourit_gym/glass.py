"""Glass containers, composited in image space like the liquid stream.

TinyRenderer cannot draw anything transparent, so glass bodies are left out of the scene's pass and rendered in a
pass of their own (white, lit as usual): its silhouette, depth and shading say where the glass is and how light
falls on it. The frame behind (the scene, the contents, the stream) then shows through the glass pixels:

* **displaced** — the curved walls act as weak lenses near the silhouette (the gradient of the blurred silhouette,
  as for the stream), so straight lines of the background bend at the glass's edges;
* **tinted** by the container's colour and slightly darkened (reflection losses at four surfaces);
* with **dark edges** where the line of sight grazes the walls (the silhouette, and the rim of the mouth where the
  glass pass's depth jumps), which is what makes a real glass visible at all;
* and **specular highlights**: two vertical streaks across each row of the silhouette, scaled by the shading
  of the glass pass (the light that falls there).

So a glass container's outline is visible but its inside is not painted: what is behind it, or in it, is.
"""

from __future__ import annotations

import cv2
import numpy as np

from .compositing import padded_box, paste, refract

EDGE_PX = 2.5  # how far from a silhouette or rim edge the darkening reaches
DEPTH_EDGE = 0.01  # m: a depth jump this large between neighbouring glass pixels is a rim seen edge-on
LENS_PX = 3.0  # background displacement at the silhouette
STREAKS = ((0.25, 0.07, 0.32), (0.82, 0.04, 0.12))  # specular streaks: (across the width, half-width, strength)


def glass_edges(glass_seg: np.ndarray, glass_depth: np.ndarray) -> np.ndarray:
    """(H, W) float in [0, 1]: 1 on the silhouette and the rim edges, fading over ``EDGE_PX``."""
    inside = (glass_seg >= 0).astype(np.uint8)
    edge = inside - cv2.erode(inside, np.ones((3, 3), np.uint8))
    depth = np.where(inside > 0, glass_depth, 0.0).astype(np.float32)
    jump = np.maximum(np.abs(cv2.Sobel(depth, cv2.CV_32F, 1, 0, ksize=1)),
                      np.abs(cv2.Sobel(depth, cv2.CV_32F, 0, 1, ksize=1)))
    edge = (edge > 0) | ((jump > DEPTH_EDGE) & (cv2.erode(inside, np.ones((3, 3), np.uint8)) > 0))
    dist = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 3)
    return np.clip(1.0 - dist / EDGE_PX, 0.0, 1.0) * inside


def _highlight(glass_seg: np.ndarray) -> np.ndarray:
    """Per glass body, the two vertical streaks a lit body of revolution shows: across each image row of its
    silhouette, a strong one at ``STREAKS[0][0]`` of the width and a faint one near the far side."""
    out = np.zeros(glass_seg.shape, np.float32)
    cols = np.arange(glass_seg.shape[1], dtype=np.float32)[None, :]
    for body in np.unique(glass_seg[glass_seg >= 0]):
        sel = glass_seg == body
        rows = sel.any(1)
        left = np.where(rows, sel.argmax(1), 0).astype(np.float32)[:, None]
        right = np.where(rows, sel.shape[1] - 1 - sel[:, ::-1].argmax(1), 1).astype(np.float32)[:, None]
        across = (cols - left) / np.maximum(right - left, 1.0)
        streaks = sum(gain * np.exp(-(((across - at) / width) ** 2)) for at, width, gain in STREAKS)
        out[sel] = streaks[sel]
    return out


def composite_glass(
    rgb: np.ndarray,
    front: np.ndarray,
    glass_rgb: np.ndarray,
    glass_depth: np.ndarray,
    glass_seg: np.ndarray,
    tints: dict[int, np.ndarray],
) -> np.ndarray:
    """``rgb`` seen through the glass where ``front`` (glass nearer than anything else); ``tints`` by body id."""
    if not front.any():
        return rgb
    crop = padded_box(glass_seg >= 0, pad=4)  # front is inside the glass pixels, so not None
    seg = glass_seg[crop]
    img = rgb[crop].astype(np.float32) / 255.0
    silhouette = cv2.GaussianBlur((seg >= 0).astype(np.float32), (0, 0), 1.5)
    behind = refract(img, silhouette, -LENS_PX)  # sampled inwards: the walls magnify what is behind them
    tint = np.ones(img.shape, np.float32)
    for body, color in tints.items():
        tint[seg == body] = 0.72 + 0.28 * np.asarray(color, np.float32)
    edges = glass_edges(seg, glass_depth[crop])[..., None]
    shade = glass_rgb[crop].astype(np.float32).mean(-1, keepdims=True) / 255.0  # the light falling on the glass
    shine = _highlight(seg)[..., None] * np.clip(shade / 0.8, 0.5, 1.2)
    through = behind * tint * 0.92 * (1.0 - 0.6 * edges) + shine
    return paste(rgb, crop, np.where(front[crop][..., None], through, img))
