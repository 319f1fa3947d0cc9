"""The hidden stream physics: drawn from the seed, and moving the landing point the way the physics says."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pourit_gym.containers import build_pour_table, capacity
from pourit_gym.liquid import Liquid, TargetGeometry
from pourit_gym.rotations import rot_x
from pourit_gym.scene_config import SEEN, SEEN_LIQUIDS, SEEN_SOURCES, SEEN_TARGETS, StreamPhysicsSpec, scene_from_dict
from pourit_gym.stream_physics import StreamPhysics, WristSensor

BODY0 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # spout toward -y, as the hand holds it
MUG, CUP = SEEN_SOURCES[0], SEEN_TARGETS[0]


def _landing(physics: StreamPhysics, tilt_deg: float = 85.0, steps: int = 120) -> tuple[float, float]:
    """Pour from a mug held still 12 cm above an empty floor; return (mean y, min release z) of landed units."""
    src = np.array([0.0, 0.3, 0.25])
    liquid = Liquid(600, 150e-6, MUG, build_pour_table(MUG), SEEN_LIQUIDS[0],
                    TargetGeometry.from_spec(CUP, capacity(CUP)), 0.0, np.random.default_rng(0), physics=physics)
    far = np.array([5.0, 5.0, 0.0])  # the target far away: every unit falls to the table
    R = rot_x(np.radians(tilt_deg)) @ BODY0
    released = []
    for _ in range(steps):
        before = liquid.emitted
        liquid.step(1 / 120, src, R, far)
        if liquid.emitted > before:
            released.append(liquid.pos[before:liquid.emitted, 2].max())
    ys = liquid.pos[: liquid.emitted, 1]
    return float(np.mean(ys)), float(min(released))


def test_the_draw_is_a_function_of_the_generator_and_respects_the_ranges():
    spec = StreamPhysicsSpec()
    a = StreamPhysics.draw(spec, np.random.default_rng(3), SEEN_SOURCES[2])
    b = StreamPhysics.draw(spec, np.random.default_rng(3), SEEN_SOURCES[2])
    c = StreamPhysics.draw(spec, np.random.default_rng(4), SEEN_SOURCES[2])
    assert a == b and a != c
    assert spec.exit_coefficient[0] <= a.exit_coefficient <= spec.exit_coefficient[1]
    assert spec.exit_angle_deg[0] <= a.exit_angle_deg <= spec.exit_angle_deg[1]
    assert a.glug_amplitude > 0  # the bottle has a neck
    assert StreamPhysics.draw(spec, np.random.default_rng(3), MUG).glug_amplitude == 0.0  # a mug does not glug
    off = StreamPhysics.draw(StreamPhysicsSpec.off(), np.random.default_rng(3), MUG)
    assert dataclasses.replace(off, glug_phase=0.0) == StreamPhysics()  # the idealised stream (a phase of no glug)


def test_a_slower_or_steeper_exit_lands_closer_to_the_lip():
    ideal, _ = _landing(StreamPhysics())
    slow, _ = _landing(StreamPhysics(exit_coefficient=0.5))
    steep, _ = _landing(StreamPhysics(exit_angle_deg=30.0))
    # the pour goes toward -y: "closer to the lip" is a larger y
    assert slow > ideal + 0.01 and steep > ideal + 0.005


def test_the_teapot_effect_releases_the_sheet_lower_and_further_back():
    _, z_free = _landing(StreamPhysics(exit_coefficient=0.5))
    y_free, _ = _landing(StreamPhysics(exit_coefficient=0.5))
    y_cling, z_cling = _landing(StreamPhysics(exit_coefficient=0.5, separation_speed=2.0, cling_drop=0.04))
    assert z_cling < z_free - 0.02  # it ran down the outer wall before falling
    assert y_cling > y_free + 0.01
    assert StreamPhysics(separation_speed=0.3, cling_drop=0.03).cling(0.4) == 0.0  # fast enough: it separates
    assert StreamPhysics(separation_speed=0.3, cling_drop=0.03).cling(0.1) == 1.0


def test_a_clinging_sheet_lands_continuously_as_the_tilt_passes_where_the_wall_flattens():
    """A sheet that clings follows the outer wall while it descends steeply and drips straight down from a flat one;
    in between the two blend. A switch (at a tilt of 78.5°) moved the landing 10 cm within half a degree."""
    clinging = StreamPhysics(exit_coefficient=0.5, separation_speed=2.0, cling_drop=0.04)
    tilts = [76.0, 77.0, 78.0, 78.5, 79.0, 80.0]
    ys = np.array([_landing(clinging, tilt_deg=t)[0] for t in tilts])
    assert np.max(np.abs(np.diff(ys))) < 0.01, ys
    assert _landing(clinging, tilt_deg=60.0)[0] > _landing(clinging, tilt_deg=88.0)[0] + 0.03  # along the wall, back


def test_glugging_pulses_the_flow_without_changing_its_mean():
    phys = StreamPhysics(glug_amplitude=0.5, glug_hz=4.0)
    t = np.linspace(0.0, 1.0, 4001)
    factors = np.array([phys.flow_factor(x) for x in t])
    assert factors.min() == pytest.approx(0.5, abs=1e-3) and factors.max() == pytest.approx(1.5, abs=1e-3)
    assert factors.mean() == pytest.approx(1.0, abs=2e-3)


def test_the_wrist_reading_lags_and_is_noisy():
    quiet = WristSensor(StreamPhysics(wrist_lag_s=0.05), 150.0, np.random.default_rng(0))
    for k in range(121):
        quiet.record(k / 120, 1.0 - k / 120)  # one second of steady pouring
    assert quiet.read(1.0) == pytest.approx(0.05, abs=1e-9)  # what was true 50 ms ago
    noisy = WristSensor(StreamPhysics(wrist_noise_ml=1.5), 150.0, np.random.default_rng(0))
    noisy.record(0.0, 0.5)
    readings = np.array([noisy.read(0.0) for _ in range(4000)])
    assert readings.std() == pytest.approx(1.5 / 150, rel=0.05) and readings.mean() == pytest.approx(0.5, abs=1e-3)


def test_episodes_draw_their_hidden_physics_from_the_seed(exact_env):
    _, a = exact_env.reset(seed=11)
    _, b = exact_env.reset(seed=11)
    _, c = exact_env.reset(seed=12)
    assert a["hidden_physics"] == b["hidden_physics"] != c["hidden_physics"]
    assert set(a["hidden_physics"]) == {f.name for f in dataclasses.fields(StreamPhysics)}


def test_the_ranges_are_a_scene_file_section_that_can_be_switched_off():
    off = scene_from_dict({"stream_physics": "off"})
    assert off.stream_physics == StreamPhysicsSpec.off()
    narrow = scene_from_dict({"stream_physics": {"exit_coefficient": [0.7, 0.7]}})
    assert narrow.stream_physics.exit_coefficient == (0.7, 0.7)
    assert narrow.stream_physics.exit_angle_deg == SEEN.stream_physics.exit_angle_deg
    with pytest.raises(ValueError, match="exit_angle_deg"):
        scene_from_dict({"stream_physics": {"exit_angle_deg": [40, 10]}})
    with pytest.raises(ValueError, match="wobble"):
        scene_from_dict({"stream_physics": {"wobble": 1}})
