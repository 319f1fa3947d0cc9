"""Scene parameters as data: presets, user scene files, and their errors."""

import json

import cv2
import numpy as np
import pytest

from policies import PoseOnlyPourer
from pourit_gym.env import PourEnv
from pourit_gym.scene_config import PRESETS, LiquidSpec, load_scene_file
from tests.helpers import EXACT_POSES, pour


def test_presets_split_seen_and_unseen():
    seen, unseen = PRESETS["seen"], PRESETS["unseen"]
    assert {x.name for x in seen.liquids} == {"water", "coffee", "tea"}
    assert {x.name for x in unseen.liquids} == {"milk", "grape_juice", "melon_juice"}
    for attr in ("sources", "targets", "backgrounds"):
        a, b = getattr(seen, attr), getattr(unseen, attr)
        assert len(a) == len(b) == 3
        assert not {x.name for x in a} & {x.name for x in b}


def test_user_defined_liquid_and_background_from_a_scene_file_render(tmp_path):
    tex = np.zeros((16, 16, 3), np.uint8)
    tex[::2] = (0, 0, 255)
    cv2.imwrite(str(tmp_path / "stripes.png"), tex)
    scene = {
        "extends": "seen",
        "liquids": [{"name": "orange_juice", "color": [1.0, 0.55, 0.05], "opacity": 1.0, "refraction": 0.0}],
        "add_backgrounds": [{"name": "red_wall", "wall_texture": "stripes.png", "table_color": [0.2, 0.2, 0.2]}],
    }
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(scene))
    cfg = load_scene_file(path)
    assert [x.name for x in cfg.liquids] == ["orange_juice"]
    assert cfg.backgrounds[-1].wall_texture == str((tmp_path / "stripes.png").resolve())

    env = PourEnv(scene=str(path), perception="none", render_mode="rgb_array", pose_noise=EXACT_POSES)
    colours = []

    def record(env, obs, info):
        f = env.render_frame()
        if f.liquid_mask.sum() > 10:
            colours.append(f.rgb[f.liquid_mask].mean(axis=0))

    info = pour(env, PoseOnlyPourer(), seed=0, on_step=record)
    assert info["liquid"] == "orange_juice"
    assert colours
    r, g, b = np.mean(colours, axis=0)
    assert r > g > b and r > 120  # the user's orange, not a built-in liquid
    env.close()


@pytest.mark.parametrize(
    "raw, message",
    [
        ({"liquids": [{"name": "x", "color": [2, 0, 0], "opacity": 0.5}]}, "color"),
        ({"liquids": [{"name": "x", "color": [1, 0, 0], "opacity": 0.5, "sparkle": 1}]}, "sparkle"),
        ({"extends": "mars"}, "mars"),
        ({"liquids": []}, "liquids must not be empty"),
        ({"backgrounds": [{"name": "b", "wall_texture": "missing.png"}]}, "missing.png"),
        ({"targets": [{"name": "t", "profile": [[0.0, 0.04], [0.0, 0.05]]}]}, "increase"),
        ({"camera": {"width": 3}}, "width"),
        ({"colour": 1}, "colour"),
    ],
)
def test_bad_scene_files_name_the_bad_value(tmp_path, raw, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=message):
        load_scene_file(path)


def test_missing_or_corrupt_scene_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_scene_file(tmp_path / "nope.json")
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_scene_file(p)


def test_liquid_spec_validates_opacity():
    with pytest.raises(ValueError, match="opacity"):
        LiquidSpec("x", (0.5, 0.5, 0.5), 1.5)


def test_the_validation_scene_shares_nothing_with_the_test_splits():
    """Choices are tuned on "validation" (docs/evaluation.md): no liquid, container, texture or colour-only
    background of "seen"/"unseen" may appear in it, and its camera differs."""
    from pourit_gym.scene_config import SCENE_NAMES, resolve_scene

    assert "validation" in SCENE_NAMES
    val = resolve_scene("validation")
    for split in ("seen", "unseen"):
        test = PRESETS[split]
        for attr in ("liquids", "sources", "targets", "backgrounds"):
            assert not {x.name for x in getattr(val, attr)} & {x.name for x in getattr(test, attr)}, (split, attr)
        assert not {x.color for x in val.liquids} & {x.color for x in test.liquids}
        test_textures = {t for b in test.backgrounds for t in (b.table_texture, b.wall_texture) if t}
        val_textures = {t for b in val.backgrounds for t in (b.table_texture, b.wall_texture) if t}
        assert val_textures and not val_textures & test_textures
        assert val.camera != test.camera


def test_the_novel_probe_scene_is_new_to_every_split():
    """The probe the README scores the shipped models on (nothing is chosen on it) must stay outside every split:
    no liquid (by name or colour), container or background of seen / unseen / validation, and its own camera."""
    from pourit_gym.scene_config import ASSETS, resolve_scene

    probe = load_scene_file(ASSETS / "scenes" / "novel_probe.json")
    for other in (PRESETS["seen"], PRESETS["unseen"], resolve_scene("validation")):
        for attr in ("liquids", "sources", "targets", "backgrounds"):
            assert not {x.name for x in getattr(probe, attr)} & {x.name for x in getattr(other, attr)}, attr
        assert not {x.color for x in probe.liquids} & {x.color for x in other.liquids}
        assert not set(probe.backgrounds) & set(other.backgrounds)
        assert probe.camera != other.camera


def test_the_narrow_scenes_hold_only_narrow_mouths_and_split_test_from_validation():
    """``narrow`` is the seen scene with targets whose mouths are 4.7–5.4 cm wide inside (a test scene);
    ``narrow_validation`` is the validation scene with other narrow targets: every setting for narrow mouths is
    tuned there, so it shares no target with ``narrow`` and nothing else with the test scenes."""
    from pourit_gym.scene_config import SCENE_NAMES, resolve_scene

    assert {"narrow", "narrow_validation"} <= set(SCENE_NAMES)
    narrow, val = resolve_scene("narrow"), resolve_scene("narrow_validation")
    for scene in (narrow, val):
        widths = [2 * t.mouth_radius for t in scene.targets]
        assert len(widths) >= 4 and all(0.046 <= w <= 0.055 for w in widths), (scene.name, widths)
        assert {t.material for t in scene.targets} == {"glass", "opaque"}
    seen, validation = PRESETS["seen"], resolve_scene("validation")
    for attr in ("liquids", "sources", "backgrounds"):
        assert getattr(narrow, attr) == getattr(seen, attr) and getattr(val, attr) == getattr(validation, attr)
    assert narrow.camera == seen.camera and val.camera == validation.camera
    tested = narrow.targets + seen.targets + PRESETS["unseen"].targets
    assert not {t.name for t in val.targets} & {t.name for t in tested}
