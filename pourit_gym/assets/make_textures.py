"""Regenerate the built-in background textures (deterministic; run once, PNGs are committed).

python -m pourit_gym.assets.make_textures
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

SIZE = 128
OUT = Path(__file__).parent / "textures"


def _noise(rng: np.random.Generator, scale: int) -> np.ndarray:
    small = rng.random((SIZE // scale + 1, SIZE // scale + 1)).astype(np.float32)
    return cv2.resize(small, (SIZE, SIZE), interpolation=cv2.INTER_CUBIC)


def make_all() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
    tex: dict[str, np.ndarray] = {}
    grain = np.sin(yy / 3.0 + 6 * _noise(rng, 16)) * 0.5 + 0.5
    tex["wood"] = np.stack([0.45 + 0.2 * grain, 0.3 + 0.15 * grain, 0.18 + 0.08 * grain], -1)
    tiles = ((xx % 32 < 2) | (yy % 32 < 2)).astype(np.float32)
    tex["tiles"] = np.repeat((0.88 - 0.4 * tiles + 0.04 * _noise(rng, 8))[..., None], 3, -1)
    weave = 0.5 + 0.25 * np.sin(xx * 1.3) * np.sin(yy * 1.3)
    tex["cloth"] = np.stack([0.75 * weave + 0.2, 0.72 * weave + 0.2, 0.6 * weave + 0.25], -1)
    poster = np.ones((SIZE, SIZE, 3), np.float32) * (0.7, 0.75, 0.8)
    for _ in range(6):
        c = rng.random(3)
        x0, y0 = rng.integers(0, SIZE - 30, 2)
        poster[y0 : y0 + rng.integers(10, 40), x0 : x0 + rng.integers(10, 40)] = c
    tex["poster"] = poster
    veins = np.abs(np.sin((xx + yy) / 9.0 + 8 * _noise(rng, 24)))
    tex["marble"] = np.repeat((0.95 - 0.35 * (veins < 0.15) - 0.05 * _noise(rng, 4))[..., None], 3, -1)
    row = (yy // 16).astype(int)
    brick_x = (xx + 16 * (row % 2)) % 32
    mortar = (yy % 16 < 2) | (brick_x < 2)
    tex["brick"] = np.where(mortar[..., None], (0.75, 0.72, 0.68), (0.55, 0.25, 0.2) + 0.08 * _noise(rng, 8)[..., None])
    tex["checker"] = np.repeat(np.where(((xx // 16 + yy // 16) % 2) == 0, 0.15, 0.35)[..., None], 3, -1)
    stripes = (xx // 12 % 2).astype(np.float32)
    tex["stripes"] = np.stack([0.9 - 0.3 * stripes, 0.85 - 0.1 * stripes, 0.7 - 0.3 * stripes], -1)
    # the validation scene's own textures (drawn after the others, so theirs do not change)
    dots = (((xx % 20) - 10) ** 2 + ((yy % 20) - 10) ** 2 < 20).astype(np.float32)
    tex["dots"] = np.stack([0.85 - 0.5 * dots, 0.8 - 0.2 * dots, 0.75 + 0.1 * dots], -1)
    plaid = 0.5 * (np.sin(xx / 5.0) > 0.6) + 0.5 * (np.sin(yy / 7.0) > 0.7) + 0.05 * _noise(rng, 8)
    tex["plaid"] = np.stack([0.6 - 0.3 * plaid, 0.3 + 0.1 * plaid, 0.25 + 0.2 * plaid], -1)
    return {k: np.clip(v, 0, 1) for k, v in tex.items()}


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for name, img in make_all().items():
        bgr = (img[..., ::-1] * 255).round().astype(np.uint8)
        cv2.imwrite(str(OUT / f"{name}.png"), bgr)
        print(OUT / f"{name}.png")


if __name__ == "__main__":
    main()
