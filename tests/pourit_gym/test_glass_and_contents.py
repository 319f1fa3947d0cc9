"""Glass containers show what is behind them; the liquid a container holds is drawn inside it."""

import dataclasses

import cv2
import numpy as np
import pytest

from pourit_gym.contents import CONTENTS_SOURCE, CONTENTS_TARGET, RESOLUTION, ContentsShape, HeldLiquid
from pourit_gym.env import PourEnv
from pourit_gym.scene_config import (
    SEEN,
    UNSEEN,
    BackgroundSpec,
    ContainerSpec,
    load_scene_file,
    resolve_scene,
)
from tests.helpers import EXACT_POSES


def _pick(base, liquid, source, target, background=None):
    def one(items, name):
        return tuple(x for x in items if x.name == name)

    changes = dict(liquids=one(base.liquids, liquid), sources=one(base.sources, source),
                   targets=one(base.targets, target))
    if background is not None:
        changes["backgrounds"] = (background,)
    return dataclasses.replace(base, **changes)


def _rot_y(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _interior(frame, body, px=3):
    """The body's pixels away from its outline (edges blend with what is beside them)."""
    sel = (frame.segmentation == body).astype(np.uint8)
    return cv2.erode(sel, np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0


def _reset_frame(scene, seed=0, **options):
    env = PourEnv(scene=scene, perception="none", pose_noise=EXACT_POSES)
    env.reset(seed=seed, options=options or None)
    frame = env.render_frame()
    bodies = env.world.source_body, env.world.target_body
    env.close()
    return frame, bodies


def test_glass_shows_the_background_and_opaque_containers_hide_it():
    """Same seed, two plain backgrounds: the glass target's pixels follow the background, the opaque
    source's do not change at all."""
    frames = []
    for table, wall in (((0.9, 0.2, 0.2), (0.2, 0.2, 0.9)), ((0.2, 0.8, 0.3), (0.9, 0.9, 0.2))):
        bg = BackgroundSpec("plain", table_color=table, wall_color=wall)
        frames.append(_reset_frame(_pick(SEEN, "coffee", "mug", "vase", bg)))
    (a, (source, target)), (b, _) = frames
    np.testing.assert_array_equal(a.segmentation, b.segmentation)
    glass = _interior(a, target)
    opaque = _interior(a, source)
    assert glass.sum() > 200 and opaque.sum() > 50
    diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max(-1)
    assert diff[glass].mean() > 40  # the background, seen through the glass
    assert diff[opaque].max() == 0  # painted: nothing behind it shows


def test_a_full_glass_source_looks_full_and_an_empty_one_empty():
    full, (source, _) = _reset_frame(_pick(SEEN, "coffee", "tall_glass", "cup"), seed=1)
    empty, _ = _reset_frame(_pick(SEEN, "coffee", "tall_glass", "cup"), seed=1, liquid_ml=0.0)
    np.testing.assert_array_equal(full.segmentation, empty.segmentation)
    visible = (full.contents == CONTENTS_SOURCE) & (full.segmentation == source)
    assert visible.sum() > 100 and not empty.contents_mask.any()
    diff = np.abs(full.rgb.astype(int) - empty.rgb.astype(int)).max(-1)
    assert diff[visible].mean() > 60  # coffee in the glass: plainly visible at reset
    assert not full.liquid_mask.any()  # and none of it is "liquid in flight"


def test_contents_fill_the_container_to_a_level_surface():
    spec = ContainerSpec("glass", ((0.0, 0.03), (0.12, 0.035)))
    shape = ContentsShape.of(spec, z_offset=-spec.height / 2)
    volume = 100e-6
    for tilt in (0.0, 0.6, 1.2):
        held = HeldLiquid(shape, np.array([0.5, 0.0, 0.3]), _rot_y(tilt),
                          volume, CONTENTS_SOURCE)
        points, surface = held.points()
        layer = np.pi * 0.035**2 * RESOLUTION  # upright, a whole grid layer lies at the level
        assert abs(points.shape[0] * shape.cell - volume) <= layer  # the counts' volume
        level = points[:, 2].max()
        top = points[surface, 2]
        assert top.min() > level - 0.006  # the surface is horizontal, whatever the tilt
    empty = HeldLiquid(shape, np.zeros(3), np.eye(3), 0.0, CONTENTS_TARGET).points()
    assert empty[0].shape == (0, 3)


def test_contents_level_follows_the_pour():
    """While pouring, the source's visible contents shrink and the target's grow, with the unit counts."""
    from policies import PoseOnlyPourer

    env = PourEnv(scene=_pick(UNSEEN, "grape_juice", "carafe", "beaker"), perception="none", pose_noise=EXACT_POSES)
    obs, _ = env.reset(seed=8)
    pol = PoseOnlyPourer()
    pol.reset()
    seen = []
    for _ in range(260):
        obs, _, terminated, _, info = env.step(pol.act(obs))
        f = env.render_frame()
        seen.append(((f.contents == CONTENTS_TARGET).sum(), info["in_target"]))
        if terminated:
            break
    assert seen[0][0] == 0 and seen[-1][1] > 0.3
    assert seen[-1][0] > 300  # the beaker (glass) shows what it received
    env.close()


def test_every_shipped_scene_has_glassware_and_a_bad_material_is_named(tmp_path):
    for scene in (SEEN, UNSEEN, resolve_scene("validation")):
        assert any(s.is_glass for s in scene.sources) and any(t.is_glass for t in scene.targets), scene.name
        assert not all(c.is_glass for c in scene.sources + scene.targets), scene.name
    with pytest.raises(ValueError, match="'metal'"):
        ContainerSpec("pan", ((0.0, 0.05), (0.05, 0.05)), material="metal")
    path = tmp_path / "scene.json"
    path.write_text('{"add_targets": [{"name": "jug", "profile": [[0, 0.04], [0.1, 0.04]], "material": 3}]}')
    with pytest.raises(ValueError, match="material must be a string, got 3"):
        load_scene_file(path)
