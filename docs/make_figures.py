"""Regenerate the figures in docs/: the same pour with transparent and opaque liquids (pour_liquids.png,
water_closeup.png), and water and coffee poured from a glass into a glass and into an opaque cup (glassware.png).

python docs/make_figures.py
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np

from policies import PoseOnlyPourer
from pourit_gym.env import PourEnv
from pourit_gym.pose_stub import PoseNoise
from pourit_gym.scene_config import PRESETS

EXACT = PoseNoise.exact()
OUT = Path(__file__).parent


def frame_mid_pour(split: str, liquid: str, seed: int = 2) -> np.ndarray:
    base = PRESETS[split]
    scene = dataclasses.replace(base, liquids=tuple(x for x in base.liquids if x.name == liquid))
    env = PourEnv(scene=scene, perception="none", pose_noise=EXACT)
    obs, info = env.reset(seed=seed)
    policy = PoseOnlyPourer()
    policy.reset()
    for _ in range(200):
        obs, _, term, trunc, info = env.step(policy.act(obs))
        if info["in_flight"] > 0 and info["poured"] > 0.25:
            break
    rgb = env.render_frame().rgb
    env.close()
    return rgb


def glass_pour(liquid: str, source: str, target: str, seed: int, moments: tuple[float, ...]) -> list[np.ndarray]:
    """Frames of one seen-scene pour with the named liquid and containers, when ``moments`` of it was poured
    (0: at reset, showing the full source)."""
    base = PRESETS["seen"]

    def one(items, name):
        return tuple(x for x in items if x.name == name)

    scene = dataclasses.replace(base, liquids=one(base.liquids, liquid), sources=one(base.sources, source),
                                targets=one(base.targets, target))
    env = PourEnv(scene=scene, perception="none", pose_noise=EXACT)
    obs, info = env.reset(seed=seed)
    policy = PoseOnlyPourer()
    policy.reset()
    frames, pending = [], list(moments)
    for _ in range(300):
        while pending and info["in_target"] >= pending[0] * env.episode.pour_request:
            frames.append(env.render_frame().rgb)
            pending.pop(0)
        if not pending:
            break
        obs, _, term, trunc, info = env.step(policy.act(obs))
        if term or trunc:
            break
    frames += [env.render_frame().rgb] * len(pending)
    env.close()
    return frames


def glassware_figure(seed: int = 5) -> np.ndarray:
    """Rows: water, coffee. Columns: the glass source at reset, mid-pour and at the end, into the glass vase and
    into the opaque cup (same seed, so only the target differs)."""
    rows = []
    for liquid in ("water", "coffee"):
        tiles = []
        for target in ("vase", "cup"):
            for i, rgb in enumerate(glass_pour(liquid, "tall_glass", target, seed, (0.0, 0.4, 0.95))):
                crop = cv2.resize(rgb[0:224, 32:256], (256, 256), interpolation=cv2.INTER_CUBIC)
                label = f"{liquid}: glass -> {'glass vase' if target == 'vase' else 'opaque cup'}" if i == 0 else ""
                cv2.putText(crop, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
                tiles.append(crop)
        rows.append(np.concatenate(tiles, 1))
    return np.concatenate(rows, 0)


def main() -> None:
    tiles = []
    for split, liquid in (("seen", "water"), ("seen", "coffee"), ("unseen", "milk"), ("unseen", "grape_juice")):
        big = cv2.resize(frame_mid_pour(split, liquid), (384, 384), interpolation=cv2.INTER_CUBIC)
        cv2.putText(big, liquid, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
        tiles.append(big)
    cv2.imwrite(str(OUT / "pour_liquids.png"), np.concatenate(tiles, 1)[..., ::-1])
    water = cv2.resize(frame_mid_pour("seen", "water")[60:190, 20:150], (390, 390), interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(OUT / "water_closeup.png"), water[..., ::-1])
    cv2.imwrite(str(OUT / "glassware.png"), glassware_figure()[..., ::-1])


if __name__ == "__main__":
    main()
