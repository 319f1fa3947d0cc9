"""What keeps a wrong perception from doing harm: readings that contradict the wrist or jump are not followed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from policies import PoseOnlyPourer, PourerConfig, VisualServoPourer
from policies.observation import ParsedObservation
from tests.policies.test_scripted import _obs

GUARDED = dict(hold_unconfirmed=True, wrist_recent=1.0, refute_visual_start=True, onset_readings=2)


@pytest.fixture(autouse=True)
def _parsed(monkeypatch):
    monkeypatch.setattr(ParsedObservation, "parse", classmethod(lambda cls, parsed: parsed))  # act() on _obs()


_OFFSET = VisualServoPourer().predicted_landing(_obs()) - _obs().target_mouth[:2]


def _aimed(distance=(0.0, 0.0), valid=True) -> ParsedObservation:
    """The target moved under the model's landing: a reading of (0, 0) is where the model says."""
    obs = _obs(distance, valid)
    return dataclasses.replace(obs, target_center=obs.target_center + np.r_[_OFFSET, 0.0])


def _at_the_pouring_point(**config) -> tuple[VisualServoPourer, np.ndarray]:
    """A servo in the search at the pouring point, after a wrist baseline of the source at rest, and a reading
    6 cm short of the model's landing (outside the mouth)."""
    pol = VisualServoPourer(PourerConfig(**config))
    pol.phase = "search"
    pol.flow.watch()
    for _ in range(6):
        pol.act(_aimed(valid=False))
    return pol, np.array([0.0, 0.06])


def test_an_onset_miss_needs_consistent_readings_when_asked():
    pol, miss = _at_the_pouring_point(**GUARDED)
    assert pol.act(_aimed(miss))[3] == 0.0 and not pol.bias.initialized  # one reading: held, not acted on
    assert pol.act(_aimed(miss + np.array([0.0, 0.002])))[3] < 0.0 and pol.bias.initialized  # the second: tilt back
    pol, miss = _at_the_pouring_point(**GUARDED)
    pol.act(_aimed(miss))
    jumped = miss + np.array([0.0, -0.05])  # 5 cm from the first: another blob, not the same stream
    pol.act(_aimed(jumped))
    assert not pol.bias.initialized and pol._seen == 1


def test_a_flow_only_perception_saw_holds_the_tilt():
    """Perception confirmed a flow the wrist has not seen: regulating toward the probe flow would open the source
    at up to max_pour_tilt_rate on a false stream; guarded, it holds."""
    for hold, opens in ((False, True), (True, False)):
        pol, miss = _at_the_pouring_point(hold_unconfirmed=hold)
        inside = np.zeros(2)  # where the model says: inside the mouth
        pol.act(_aimed(inside))
        pol.act(_aimed(inside))
        assert pol.phase == "probe" and not pol.wrist_confirmed
        tilt = pol.act(_aimed(inside))[3]
        assert (tilt > 0.0) == opens and tilt >= 0.0


def test_an_onset_miss_the_wrist_never_confirms_is_undone():
    for refute in (False, True):
        pol, miss = _at_the_pouring_point(refute_visual_start=refute)
        pol.act(_aimed(miss))  # one confident reading outside the mouth starts the estimate (onset_readings 1)
        assert pol.bias.initialized and pol.phase == "search"
        for _ in range(int(round(pol.config.wrist_confirm_time / pol.control_dt)) + 1):
            pol.act(_aimed(valid=False))  # the fill never moves
        assert pol.bias.initialized != refute
        assert (pol.correction == pytest.approx([0.0, 0.0])) == refute


@pytest.mark.parametrize("wrist_recent", [0.0, 1.0])
def test_a_miss_perception_alone_reports_long_after_the_wrist_saw_flow_does_not_tilt_back(wrist_recent):
    """The estimate says the stream lands 6 cm beyond the mouth and perception keeps reporting it, but the wrist has
    seen no flow for 5 s: guarded, the servo does not tilt back on perception alone. (The servo that tilts back for a
    stream landing beyond the mouth, ``beyond_miss_holds=False``; by default such a miss holds the tilt, and a stream
    landing short holds it anyway, ``short_miss_holds``.)"""
    pol = VisualServoPourer(PourerConfig(wrist_recent=wrist_recent, beyond_miss_holds=False))
    pol.phase, pol.wrist_confirmed, pol.setpoint = "pour", True, 0.1
    beyond = np.array([0.0, -0.06])
    for _ in range(2):
        pol.bias.update(beyond)
    pol.act(_aimed(beyond))
    pol.since_wrist_flow = 5.0
    tilt = pol.act(_aimed(beyond))[3]
    assert pol.sees_stream() and np.linalg.norm(pol.correction - beyond) < 0.01
    assert tilt >= 0.0 if wrist_recent else tilt < 0.0


def test_a_perception_that_sees_a_stream_long_before_the_wrist_sees_flow_is_not_followed():
    """A mask on a glass edge reports a confident stream from the approach on; past ``dry_reading_limit`` seconds
    of that with no flow at the wrist, the servo forgets it and pours blind for the rest of the episode."""
    for limit in (float("inf"), 1.0):
        pol = VisualServoPourer(PourerConfig(dry_reading_limit=limit, dry_reading_decay=0.0))  # (decay: below)
        pol.act(_aimed(valid=False))  # (the model's landing is known from the second step on)
        for _ in range(12):  # approach: the source still tilting, nothing flows
            pol.act(_aimed(np.array([0.0, 0.06])))
        assert pol.blind == (limit == 1.0)
        pol.phase = "search"
        pol.flow.watch()
        for _ in range(6):
            pol.act(_aimed(np.array([0.0, 0.06])))
        assert pol.bias.initialized != pol.blind and pol.sees_stream() != pol.blind


def test_without_readings_the_servo_pours_as_the_pose_only_pourer_does():
    """A perception that sees nothing (a trickle it cannot make out) leaves the servo the pose-only pourer, step
    for step: it ramps to the working flow when the pose-only pourer does, not after waiting at the probe flow
    for readings, where a trickle landing outside the mouth spills unseen."""
    pourers = [PoseOnlyPourer(), VisualServoPourer()]
    for pol in pourers:
        pol.phase = "search"  # arrived at the pouring point
        pol.flow.watch()
    rng = np.random.default_rng(0)
    fill, phases, actions = 0.9, [[], []], [[], []]
    for k in range(40):
        if k >= 6:  # the flow starts: 4 % of the liquid a second, the probe flow
            fill -= 0.04 * pourers[0].control_dt
        obs = dataclasses.replace(_aimed(valid=False), fill=fill + float(rng.normal(0.0, 0.002)))
        for i, pol in enumerate(pourers):
            actions[i].append(pol.act(obs))
            phases[i].append(pol.phase)
    assert "pour" in phases[0] and phases[1] == phases[0]
    np.testing.assert_array_equal(np.stack(actions[1]), np.stack(actions[0]))


def test_readings_of_a_flow_perception_confirmed_do_not_count_as_dry():
    """The dry-reading limit is for streams seen before any onset (the approach, the search): once perception has
    confirmed a flow, the wrist confirms it or refutes it within ``wrist_confirm_time``; a trickle the wrist is
    slow to see must not blind the servo to readings that are true."""
    pol, _ = _at_the_pouring_point()
    inside = np.zeros(2)  # where the model says: inside the mouth
    pol.act(_aimed(inside))
    pol.act(_aimed(inside))
    assert pol.phase == "probe" and not pol.wrist_confirmed  # perception confirmed the flow, the wrist not yet
    for _ in range(int(round(0.8 / pol.control_dt))):  # past dry_reading_limit, within wrist_confirm_time
        pol.act(_aimed(inside))
    assert pol.config.dry_reading_limit < 0.8 < pol.config.wrist_confirm_time
    assert not pol.blind and pol.bias.initialized


def test_a_phantom_that_flickers_does_not_add_up_to_one_that_stays():
    """The dry count decays with ``dry_reading_decay``: one confident reading every 0.4 s over 4 s (a blob that
    comes and goes on a glass edge) adds up past the limit without decay and blinds the servo, with decay it does
    not; a phantom seen on every frame still blinds it, a little later than without."""
    flicker = [k % 4 == 0 for k in range(40)]
    steady = [True] * 12
    # (the 6th reading of 0.1 s passes the 0.5 s limit; with a 1 s time constant the 7th: 0.53 s)
    for decay, frames, blinded_after in ((0.0, flicker, 20), (1.0, flicker, None), (0.0, steady, 5),
                                         (1.0, steady, 6)):
        pol = VisualServoPourer(PourerConfig(dry_reading_decay=decay))
        pol.act(_aimed(valid=False))  # (the model's landing is known from the second step on)
        blinded = None
        for k, seen in enumerate(frames):
            pol.act(_aimed(np.array([0.0, 0.06])) if seen else _aimed(valid=False))
            if pol.blind and blinded is None:
                blinded = k
        assert pol.phase == "approach" and blinded == blinded_after, (decay, blinded)
