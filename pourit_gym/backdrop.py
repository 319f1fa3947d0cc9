"""Textured table and wall, mapped in image space.

TinyRenderer's own texturing maps one image over a whole box face and cannot
drop a texture once set, so backgrounds are textured here instead: the table
and wall are rendered in a neutral grey (which carries the lighting), and the
pixels the renderer attributes to them are replaced by the texture sampled at
the ray's hit point on the plane, times that shading. The texture maps depend
only on the camera, so they are computed once per episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from .camera import Camera

NEUTRAL = 0.8  # base colour of a textured surface: rendered / NEUTRAL is the lighting
TILE = 0.4  # m covered by one repetition of a texture image


@lru_cache(maxsize=64)
def load_texture(path: str) -> np.ndarray:
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"could not read texture image file {path!r}")
    return img[..., ::-1].astype(np.float32) / 255.0


@dataclass(frozen=True)
class PlaneTexture:
    body: int
    image: np.ndarray  # (H, W, 3) float in [0,1]: the texture as the camera sees it on the plane


def plane_texture(
    camera: Camera, body: int, texture_path: str, origin: np.ndarray, u_axis: np.ndarray, v_axis: np.ndarray
) -> PlaneTexture:
    """Sample ``texture_path`` tiled over the plane spanned by ``u_axis``/``v_axis`` through ``origin``."""
    tex = load_texture(texture_path)
    h, w = camera.height, camera.width
    vs, us = np.mgrid[0:h, 0:w].astype(np.float64)
    K_inv = np.linalg.inv(camera.K)
    rays_cam = np.stack([us, vs, np.ones_like(us)], -1) @ K_inv.T
    rays = rays_cam @ camera.rotation.T
    normal = np.cross(u_axis, v_axis)
    denom = rays @ normal
    safe = np.where(np.abs(denom) > 1e-9, denom, 1e-9)
    kappa = ((origin - camera.eye) @ normal) / safe
    hits = camera.eye + rays * kappa[..., None]
    uu = (hits - origin) @ u_axis / TILE * tex.shape[1]
    vv = (hits - origin) @ v_axis / TILE * tex.shape[0]
    # texels per pixel: far away one pixel covers many texels, so sample a blurred level (mip-mapping)
    footprint = np.maximum(np.hypot(*np.gradient(uu)), np.hypot(*np.gradient(vv)))
    level = np.clip(np.floor(np.log2(np.maximum(footprint, 1.0))), 0, 4).astype(int)
    image = np.zeros((h, w, 3), np.float32)
    for lv in range(5):
        sel = level == lv
        if not sel.any():
            continue
        tex_lv = cv2.GaussianBlur(tex, (0, 0), 0.5 * 2**lv) if lv else tex
        mu = (uu % tex.shape[1]).astype(np.float32)
        mv = (vv % tex.shape[0]).astype(np.float32)
        sampled = cv2.remap(tex_lv, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        image[sel] = sampled[sel]
    return PlaneTexture(body, image)


def apply_textures(rgb: np.ndarray, segmentation: np.ndarray, layers: list[PlaneTexture]) -> np.ndarray:
    if not layers:
        return rgb
    out = rgb.astype(np.float32)
    for layer in layers:
        sel = segmentation == layer.body
        shade = out[sel] / (NEUTRAL * 255.0)
        out[sel] = layer.image[sel] * shade * 255.0
    return np.clip(out, 0, 255).astype(np.uint8)
