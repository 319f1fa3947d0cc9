"""Camera frames: layered rendering, transparency, camera model."""

import dataclasses

import cv2
import numpy as np
import pytest

from policies import PoseOnlyPourer
from pourit_gym.env import PourEnv
from pourit_gym.scene_config import SEEN, UNSEEN
from tests.helpers import EXACT_POSES


def _mid_pour(scene, seed=2):
    env = PourEnv(scene=scene, perception="none", pose_noise=EXACT_POSES)
    obs, info = env.reset(seed=seed)
    pol = PoseOnlyPourer()
    pol.reset()
    for _ in range(200):
        obs, _, _, _, info = env.step(pol.act(obs))
        if info["in_flight"] > 0 and info["poured"] > 0.25:
            return env
    raise AssertionError("no stream")


def _opaque(scene):
    def paint(specs):
        return tuple(dataclasses.replace(c, material="opaque") for c in specs)

    return dataclasses.replace(scene, sources=paint(scene.sources), targets=paint(scene.targets))


@pytest.mark.parametrize("glass", [False, True])
def test_layered_render_equals_a_single_full_render(glass):
    """Every pixel that shows neither liquid nor glass is the single TinyRenderer pass's, and so are depth and ids
    (glass included: the segmentation still says where a glass container is). "Shows" has a margin of 4 px: with
    2 px, the mid-pour state the pourer reaches since it plans over the target's mouth (2026-12-24) differs in 18
    pixels 2-5 px from the liquid's masks. They are a thin sliver of held liquid: its blurred coverage stays under
    the 0.5 that labels ``Frame.contents`` (0.03-0.45 there), so the renderer composites it but never labels it."""
    env = _mid_pour(UNSEEN if glass else _opaque(UNSEEN))
    assert bool(env.renderer.glass) == glass
    frame = env.render_frame()
    full, depth, seg = env.renderer.render_single_pass()  # one TinyRenderer pass over the whole scene
    np.testing.assert_array_equal(seg, frame.segmentation)
    np.testing.assert_allclose(depth, frame.depth, rtol=1e-6)
    wet = frame.liquid_mask | (_coverage(env) > 0) | frame.contents_mask
    wet = cv2.dilate(wet.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    see_through = np.isin(frame.segmentation, list(env.renderer.glass))
    see_through = cv2.dilate(see_through.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    dry = ~(wet | see_through)
    assert dry.mean() > 0.8
    np.testing.assert_array_equal(full[dry], frame.rgb[dry])
    env.close()


def _coverage(env):
    from pourit_gym.liquid_render import draw_stream

    f = env.render_frame()
    cov, _ = draw_stream(env.camera, f.depth, env.liquid.flying_positions(), env.liquid.radius[env.liquid.fly])
    return cov


def _only(liquid_name, base=SEEN):
    return dataclasses.replace(base, liquids=tuple(x for x in base.liquids if x.name == liquid_name))


def test_clear_liquid_shows_the_background_and_opaque_liquid_hides_it():
    """Same seed, same trajectory: water's stream pixels stay close to what is behind them, coffee's don't."""
    diffs = {}
    for name in ("water", "coffee"):
        env = _mid_pour(_only(name))
        f = env.render_frame()
        assert f.liquid_mask.sum() > 20
        env.liquid.fly = env.liquid.fly[:0]  # the same frame without the liquid: the background behind it
        behind = env.render_frame(refresh=True).rgb
        d = np.abs(f.rgb.astype(float) - behind.astype(float))[f.liquid_mask].mean()
        diffs[name] = d
        env.close()
    assert diffs["water"] < 0.5 * diffs["coffee"]
    assert diffs["water"] > 1.0  # but water is not invisible: tint, distortion, highlights


def test_projection_matches_the_renderer():
    env = PourEnv(perception="none")
    env.reset(seed=0)
    f = env.render_frame()
    tgt = env.true_target_mouth() - np.array([0, 0, env.episode.target.height / 2])
    uv, z = env.camera.project(tgt[None])
    u, v = np.round(uv[0]).astype(int)
    assert f.segmentation[v, u] == env.world.target_body
    assert f.depth[v, u] == pytest.approx(z[0], abs=0.06)  # the target's surface is in front of its axis
    env.close()


def test_intrinsics_follow_the_camera_spec():
    env = PourEnv(perception="none")
    env.reset(seed=0)
    K = env.camera.K
    f = 0.5 * 256 / np.tan(np.radians(SEEN.camera.fov_deg) / 2)
    np.testing.assert_allclose(K, [[f, 0, 127.5], [0, f, 127.5], [0, 0, 1]])
    R = env.camera.T_world_cam[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert env.camera.gravity_cam @ np.array([0, 1, 0]) > 0.8  # image "down" is roughly gravity
    env.close()


def test_the_oracles_mask_alone_is_the_frames_mask():
    """The oracle reads the ground-truth mask rendered without the image (no glass pass, no compositing): it must
    be the very mask of the full frame, glass and held liquid included."""
    from policies import PoseOnlyPourer, PourerConfig
    from pourit_gym.env import PourEnv

    env = PourEnv(scene="novel_probe", perception="oracle")  # glass containers, a clear liquid
    policy = PoseOnlyPourer(PourerConfig(control_hz=env.control_hz))
    obs, _ = env.reset(seed=1)
    stream_pixels = 0
    for _ in range(90):
        obs, _, terminated, truncated, _ = env.step(policy.act(obs))
        alone = env.render_liquid_mask()  # no frame rendered yet this step: the mask-only path
        np.testing.assert_array_equal(alone, env.render_frame().liquid_mask)
        stream_pixels += int(alone.sum())
        if terminated or truncated:
            break
    glass = bool(env.renderer.glass)
    env.close()
    assert glass and stream_pixels > 100  # glass in view, and a stream was drawn
