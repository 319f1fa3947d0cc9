"""The pourers' mechanisms, on hand-made observations and tiny episodes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from policies import PoseOnlyPourer, PourerConfig, VisualServoPourer
from policies.flow_estimate import WristFlowEstimator
from policies.landing import LandingBiasEstimator, ballistic_lead
from policies.scripted import planned_clearance
from policies.observation import ParsedObservation


def test_the_bias_estimate_converges_on_a_constant_offset_and_rejects_one_outlier():
    rng = np.random.default_rng(0)
    est = LandingBiasEstimator()
    truth = np.array([0.004, 0.045])
    for k in range(30):
        reading = truth + rng.normal(0, 0.003, 2)
        if k == 12:
            assert not est.update(np.array([0.0, -0.09]))  # one false blob, 13 cm off: rejected
        est.update(reading)
    assert np.linalg.norm(est.bias - truth) < 0.004
    assert est.initialized and est.accepted == 30


def test_a_consistent_jump_restarts_the_estimate_but_scattered_outliers_do_not():
    est = LandingBiasEstimator(max_rejections=3)  # (the default is 2)
    for _ in range(5):
        est.update(np.array([0.0, 0.05]))
    for _ in range(3):  # the stream separated: it now lands 7 cm further on, consistently
        est.update(np.array([0.0, -0.02]))
    assert est.bias == pytest.approx([0.0, -0.02])
    for y in (0.2, -0.2, 0.15, -0.15):  # scattered nonsense never takes over
        est.update(np.array([0.0, y]))
    assert est.bias == pytest.approx([0.0, -0.02])


def test_the_flow_estimate_follows_a_steady_pour_through_the_noise():
    flow = WristFlowEstimator(window=5, dt=0.1)
    rng = np.random.default_rng(1)
    flow.watch()
    for _ in range(10):  # at rest: the onset detector stays quiet
        flow.update(1.0 + rng.normal(0, 0.005))
        assert not flow.flow_confirmed()
    confirmed = []
    for k in range(1, 30):  # 10 % of the liquid per second
        flow.update(1.0 - 0.1 * k * 0.1 + rng.normal(0, 0.005))
        confirmed.append(flow.flow_confirmed())
    assert any(confirmed[:4])  # within 0.4 s, i.e. 4 % poured, against 0.5 % of noise per reading
    assert flow.rate == pytest.approx(0.1, abs=0.03) and flow.poured == pytest.approx(0.29, abs=0.02)


def _obs(distance=(0.0, 0.0), valid=True, confidence=0.9) -> ParsedObservation:
    z = np.zeros(3)
    axes = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # spout toward -y
    return ParsedObservation(ee=np.array([0.6, 0.2, 0.3]), tilt=1.2, fill=0.9, request=0.6,
                             source_center=np.array([0.6, 0.1, 0.25]), source_axes=axes,
                             source_size=np.array([0.1, 0.07]), target_center=np.array([0.6, 0.0, 0.05]),
                             target_axes=np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),
                             target_size=np.array([0.1, 0.09]), target_velocity=z,
                             distance=np.asarray(distance, float), distance_valid=valid,
                             distance_confidence=confidence)


def test_misses_are_measured_against_the_estimated_mouth_not_the_box():
    """A necked target: its box is 9 cm wide, its mouth 5; the pourer reads the mouth (and falls back to the box only
    for an observation that does not carry one)."""
    raw = {"ee_position": np.zeros(3), "tilt": [1.0], "source_fill": [1.0], "pour_request": [0.6],
           "source_pose": [0.6, 0.1, 0.25, 0, 0, 0, 1], "source_size": [0.1, 0.07],
           "target_pose": [0.6, 0.0, 0.05, 0, 0, 0, 1], "target_size": [0.11, 0.09], "target_velocity": np.zeros(3),
           "liquid_distance": np.zeros(3)}
    with_mouth = ParsedObservation.parse({**raw, "target_mouth_diameter": [0.05]})
    assert with_mouth.target_mouth_radius == pytest.approx(0.025)
    assert ParsedObservation.parse(raw).target_mouth_radius == pytest.approx(0.045)
    cfg = PourerConfig()
    assert planned_clearance(cfg, with_mouth) == pytest.approx(cfg.min_clearance)  # low over the narrow mouth
    assert planned_clearance(cfg, ParsedObservation.parse(raw)) == pytest.approx(cfg.clearance)


def test_the_corridor_accepts_liquid_from_the_lip_and_not_a_blob_elsewhere():
    pol = VisualServoPourer()
    obs = _obs()
    predicted = pol.predicted_landing(obs)
    lip = obs.source_lip(pol.config.mouth_fraction)[:2]
    assert pol.corridor_weight(predicted, predicted, obs) == 1.0
    assert pol.corridor_weight(lip + np.array([0.0, 0.01]), predicted, obs) == 1.0  # clung: just below the lip
    assert pol.corridor_weight(lip + np.array([0.0, 0.15]), predicted, obs) == 0.0  # far behind the lip
    assert pol.corridor_weight(predicted + np.array([0.1, 0.0]), predicted, obs) == 0.0  # beside the plane


def test_the_servo_estimates_the_bias_against_the_prediction_and_ignores_unsure_readings():
    pol = VisualServoPourer()
    pol.phase = "pour"
    obs = _obs()
    pol._predicted = pol.predicted_landing(obs)  # what act() records each step
    offset = np.array([0.0, 0.03])  # the stream lands 3 cm short of the model, toward the source
    reading = pol._predicted + offset - obs.target_mouth[:2]
    pol.update_correction(_obs(reading, confidence=0.05))  # unsure: ignored
    assert pol.correction == pytest.approx([0.0, 0.0])
    for _ in range(3):
        pol.update_correction(_obs(reading))
    pol.update_correction(_obs(valid=False))  # the aim follows the estimate
    assert pol.correction == pytest.approx(offset, abs=1e-9)
    pol.update_correction(_obs(reading, valid=False))  # no stream: nothing changes
    assert pol.correction == pytest.approx(offset, abs=1e-9)
    pol.reset()
    assert pol.correction == pytest.approx([0.0, 0.0]) and pol.phase == "approach"


def test_the_plan_model_and_its_config():
    assert ballistic_lead(0.35, 0.08) == pytest.approx(0.35 * np.sqrt(2 * 0.08 / 9.81))
    with pytest.raises(ValueError, match="control_hz"):
        PourerConfig(control_hz=0.5)
    assert PoseOnlyPourer(PourerConfig(control_hz=20)).control_dt == pytest.approx(0.05)


ONSET_PEAK_ML_S = 35.0  # the stated bound on the flow in the first second of a pour (the old plan: 40–59)


@pytest.fixture(scope="module")
def steady_env():
    """Hidden physics on, but no glug: a bottle's pulses are not its onset."""
    from pourit_gym.env import PourEnv
    from tests.helpers import EXACT_POSES

    env = PourEnv(perception="none", pose_noise=EXACT_POSES, stream_physics={"glug_amplitude": [0.0, 0.0]})
    yield env
    env.close()


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_onset_is_gentle(steady_env, seed):
    """The first second of flow stays under the stated peak: the onset is searched for, not overshot."""
    env = steady_env
    obs, info = env.reset(seed=seed)
    pol = PoseOnlyPourer()
    pol.reset()
    flows, phases = [], []
    for _ in range(200):
        obs, _, terminated, truncated, info = env.step(pol.act(obs))
        flows.append(info["flow_rate_ml_s"])
        phases.append(pol.phase)
        if terminated or truncated:
            break
    start = next(i for i, f in enumerate(flows) if f > 0)
    assert max(flows[start:start + 10]) <= ONSET_PEAK_ML_S
    assert phases[-1] == "stop" and info["poured"] >= 0.9 * env.pour_request


class _FalseBlobs:
    """A perception that sees a blob on the table beside the target every frame: confident nonsense."""

    def predict(self, rgb):
        mask = np.zeros(rgb.shape[:2], bool)
        mask[200:215, 30:45] = True
        return mask


def test_a_poor_perception_degrades_the_servo_to_the_open_loop_pourer():
    """Blobs outside the physics corridor never move the aim: the servo pours as it does with no readings at all
    (the open-loop plan; it only waits longer than the pose-only pourer for readings before ramping up)."""
    from policies.evaluate import evaluate

    blind = evaluate("PourIt/PourStatic-v0", VisualServoPourer(), episodes=2, seed=0)  # perception "none"
    fooled = evaluate("PourIt/PourStatic-v0", VisualServoPourer(), episodes=2, seed=0, perception=_FalseBlobs())
    for a, b in zip(blind, fooled):
        assert (b.success, b.steps) == (a.success, a.steps)
        assert b.in_target == pytest.approx(a.in_target) and b.spilled == pytest.approx(a.spilled)


def test_a_stream_only_perception_sees_is_refuted_by_the_wrist(monkeypatch):
    """Two confident readings confirm a flow as the wrist would; if the wrist never sees it, it was a false stream:
    the servo forgets what it taught, searches on, and leaves the onset to the wrist for the rest of the episode."""
    monkeypatch.setattr(ParsedObservation, "parse", classmethod(lambda cls, parsed: parsed))  # act() on _obs()
    pol = VisualServoPourer()
    pol.phase = "search"  # arrived at the pouring point
    pol.flow.watch()
    obs = _obs()
    false_stream = pol.predicted_landing(obs) + np.array([0.0, 0.03]) - obs.target_mouth[:2]
    for _ in range(6):
        pol.act(_obs(valid=False))  # the wrist's baseline: the source at rest (fill 0.9 every reading)
    pol.act(_obs(false_stream))
    pol.act(_obs(false_stream))
    assert pol.phase == "probe" and not pol.wrist_confirmed and not pol.aimed()  # no ramp on perception alone
    pol.act(_obs(false_stream))
    assert np.linalg.norm(pol.correction) > 0.0  # it did start to aim with it
    for _ in range(int(round(pol.config.wrist_confirm_time / pol.control_dt))):
        pol.act(_obs(false_stream))  # the fill never moves
    assert pol.phase == "search" and pol.correction == pytest.approx([0.0, 0.0]) and not pol.bias.initialized
    for _ in range(4):
        pol.act(_obs(false_stream))
    assert pol.phase == "search" and not pol.sees_stream()  # perception no longer confirms, nor holds the tilt


@pytest.mark.parametrize("restart", [True, False])
def test_a_stream_seen_during_the_pre_tilt_confirms_nothing(monkeypatch, restart):
    """A stream perception reports while the source still tilts toward ``pre_tilt`` (before the wrist watches) is
    counted as dry readings; when the search begins it no longer counts toward confirming a flow, so seen on in
    the search it blinds the servo instead of taking it straight to the probe flow (where a false wrist onset
    then confirmed it: the phantom stream of ``benchmarks.wrong_perception``)."""
    monkeypatch.setattr(ParsedObservation, "parse", classmethod(lambda cls, parsed: parsed))  # act() on _obs()
    if not restart:  # the behaviour before, for contrast
        monkeypatch.setattr(VisualServoPourer, "begin_search", lambda self: None)
    pol = VisualServoPourer(PourerConfig(dry_reading_decay=0.0))  # the count exactly at the limit: no decay
    cfg, obs = pol.config, _obs()
    clearance = planned_clearance(cfg, obs)
    aim = obs.target_mouth + np.array([0.0, ballistic_lead(cfg.exit_speed, clearance), clearance])
    arrived = dataclasses.replace(obs, source_center=obs.source_center + aim - obs.source_lip(cfg.mouth_fraction))
    phantom = pol.predicted_landing(arrived) + np.array([0.0, 0.03]) - arrived.target_mouth[:2]
    pol.act(dataclasses.replace(arrived, tilt=0.0, distance_valid=False))  # the carry starts upright: nothing seen
    readings = int(round(cfg.dry_reading_limit / pol.control_dt))
    for _ in range(readings - 1):
        pol.act(dataclasses.replace(arrived, distance=phantom, tilt=0.5))  # tilting toward pre_tilt
    assert pol.phase == "approach" and pol.stream_confirmed() and not pol.blind
    pol.act(dataclasses.replace(arrived, distance=phantom, tilt=cfg.pre_tilt))  # pre-tilt reached: the search
    assert pol._dry_seen == pytest.approx(cfg.dry_reading_limit)  # the limit reached, not passed
    if restart:
        assert pol.phase == "search" and not pol.stream_confirmed()
        pol.act(dataclasses.replace(arrived, distance=phantom, tilt=cfg.pre_tilt))
        assert pol.phase == "search" and pol.blind and not pol.sees_stream()
    else:
        assert pol.phase == "probe" and not pol.wrist_confirmed  # confirmed by perception alone, in one step


@pytest.mark.parametrize("enabled", [True, False])
def test_the_first_confident_reading_of_a_miss_starts_the_estimate_and_stops_the_flow(monkeypatch, enabled):
    """Before a bias estimate exists, one confident reading outside the mouth starts it and tilts back at once (the
    lagging wrist may not have seen the flow yet); one inside the mouth holds the search's tilt, as before; once an
    estimate exists, a single reading no longer can (the estimate's gate decides)."""
    monkeypatch.setattr(ParsedObservation, "parse", classmethod(lambda cls, parsed: parsed))  # act() on _obs()
    obs = _obs()
    offset = VisualServoPourer().predicted_landing(obs) - obs.target_mouth[:2]

    def aimed_obs(distance=(0.0, 0.0), valid=True) -> ParsedObservation:
        """The target moved under the model's landing: a reading of (0, 0) is where the model says."""
        return dataclasses.replace(_obs(distance, valid), target_center=obs.target_center + np.r_[offset, 0.0])

    def first_reaction(distance, estimated: bool = False) -> tuple[float, VisualServoPourer]:
        pol = VisualServoPourer(PourerConfig(onset_tilt_back=enabled))
        pol.phase = "search"  # arrived at the pouring point
        pol.flow.watch()
        for _ in range(6):
            pol.act(aimed_obs(valid=False))  # the source at rest
        if estimated:  # a bias estimate exists already
            pol.bias.update(np.zeros(2))
            pol.bias.update(np.zeros(2))
        return float(pol.act(aimed_obs(distance))[3]), pol

    clung = np.array([0.0, 0.06])  # 6 cm short of the model's landing, toward the source: outside the mouth
    assert np.linalg.norm(clung) > obs.target_mouth_radius
    tilt, pol = first_reaction(clung)
    if enabled:
        assert tilt < 0.0 and pol.bias.initialized and pol.correction == pytest.approx(clung, abs=1e-9)
    else:
        assert tilt == 0.0 and not pol.bias.initialized  # held, waiting for a second reading or the wrist
    tilt, pol = first_reaction((0.0, 0.01))
    assert tilt == 0.0 and not pol.bias.initialized  # inside the mouth: hold the tilt, as before
    tilt, pol = first_reaction(clung, estimated=True)
    assert tilt == 0.0 and pol.correction == pytest.approx([0.0, 0.0])  # the estimate's gate decides


def test_the_estimate_can_start_from_one_reading_and_refuses_a_bad_one():
    est = LandingBiasEstimator()
    est.start(np.array([0.0, 0.05]))
    assert est.initialized and est.bias == pytest.approx([0.0, 0.05])
    for _ in range(2):  # a wrong start is undone as a changed stream is: two consistent rejections
        est.update(np.array([0.0, -0.01]))
    assert est.bias == pytest.approx([0.0, -0.01])
    with pytest.raises(ValueError, match="nan"):
        est.start(np.array([np.nan, 0.0]))


def test_a_flow_that_starts_with_the_watch_is_confirmed_against_the_readings_before_it():
    """The pre-tilt may reach the onset: liquid leaves as the search starts. The readings from before the watch
    (the source at rest) are the baseline, so the wrist confirms that flow as soon as one that starts later."""
    flow = WristFlowEstimator(window=5, dt=0.1)
    rng = np.random.default_rng(2)
    for _ in range(6):  # carried upright: nothing leaves
        flow.update(1.0 + rng.normal(0, 0.003))
    flow.watch()
    confirmed = []
    for k in range(1, 12):  # 5 % of the liquid a second, from the first reading of the watch on
        flow.update(1.0 - 0.05 * k * 0.1 + rng.normal(0, 0.003))
        confirmed.append(flow.flow_confirmed())
    assert any(confirmed[:5])  # within 0.5 s (2.5 % poured)
    blind = WristFlowEstimator(window=5, dt=0.1, prior=0)  # without them the flow is its own baseline
    rng = np.random.default_rng(2)
    for _ in range(6):
        blind.update(1.0 + rng.normal(0, 0.003))
    blind.watch()
    late = []
    for k in range(1, 12):
        blind.update(1.0 - 0.05 * k * 0.1 + rng.normal(0, 0.003))
        late.append(blind.flow_confirmed())
    assert not any(late[:5])


def test_the_servo_counts_each_camera_frame_once():
    """Between frames the observation repeats the last reading (``distance_age`` > 0): it must not count again —
    toward the two readings that confirm a stream, the bias estimate or the dry-reading limit."""
    pol = VisualServoPourer(PourerConfig(dry_reading_decay=0.0))  # (the count in whole frames: no decay)
    pol.phase = "search"
    obs = _obs()
    pol._predicted = pol.predicted_landing(obs)
    reading = pol._predicted - obs.target_mouth[:2]
    pol.update_correction(_obs(reading))
    assert pol._seen == 1 and not pol.stream_confirmed()
    repeated = dataclasses.replace(_obs(reading), distance_age=0.1)
    pol.update_correction(repeated)
    assert pol._seen == 1 and not pol.stream_confirmed() and pol._dry_seen == pytest.approx(0.1)
    pol.update_correction(_obs(reading))  # the next frame: its reading stands for the 0.2 s since the last one
    assert pol._seen == 2 and pol.stream_confirmed() and pol._dry_seen == pytest.approx(0.3)


def test_the_lip_comes_lower_over_a_small_mouth_only():
    from policies.scripted import planned_clearance

    cfg = PourerConfig()
    wide, slim, tiny = (dataclasses.replace(_obs(), target_size=np.array([0.1, d])) for d in (0.09, 0.06, 0.02))
    assert planned_clearance(cfg, wide) == pytest.approx(cfg.clearance)  # 4.5 cm: the wide mouths' plan
    assert planned_clearance(cfg, slim) == pytest.approx(2.0 * 0.03)  # 3 cm: two radii above it
    assert planned_clearance(cfg, tiny) == pytest.approx(cfg.min_clearance)  # 1 cm: never closer than 5 cm
    with pytest.raises(ValueError, match="min_clearance"):
        PourerConfig(min_clearance=0.1)
    with pytest.raises(ValueError, match="clearance_per_radius"):
        PourerConfig(clearance_per_radius=-1.0)


def test_the_flow_slope_follows_the_readings_stays_physical_and_skips_outliers():
    from policies.landing import FlowSlopeEstimator

    est = FlowSlopeEstimator()
    assert est.slope == 0.0
    for flow in np.linspace(0.04, 0.18, 15):  # a sheet separating as the flow grows: it lands farther out
        est.update(float(flow), 0.03 - 0.3 * (flow - 0.04))
    assert -0.3 <= est.slope < -0.25  # shrunk a little toward 0 by the ridge
    est.update(0.18, 0.5)  # a blob half a metre away: not this stream
    assert -0.3 <= est.slope < -0.25
    est.update(float("nan"), 0.0)
    est.update(0.1, 0.0, weight=0.0)  # ignored, not a crash
    assert -0.3 <= est.slope < -0.25
    est.reset()
    for flow in np.linspace(0.04, 0.18, 15):  # more flow landing nearer the lip is not physics: no slope
        est.update(float(flow), 0.3 * flow)
    assert est.slope == 0.0
    one_flow = FlowSlopeEstimator()
    for along in (0.01, -0.01, 0.02):  # readings at one flow say nothing about a slope
        one_flow.update(0.04, along)
    assert one_flow.slope == 0.0
    with pytest.raises(ValueError, match="ridge"):
        FlowSlopeEstimator(ridge=0.0)


def test_with_a_flow_slope_the_servo_aims_for_the_flow_it_is_about_to_pour():
    """The estimate is held at the probe flow; the aim moves along the pour with the setpoint by the fitted slope,
    between readings too, so a stream that will land farther out as the flow ramps is aimed for before it does."""
    cfg = PourerConfig()
    pol = VisualServoPourer(cfg)
    pol.phase = "pour"
    obs = _obs()
    pol._predicted = pol.predicted_landing(obs)
    for flow in np.linspace(cfg.probe_flow, 0.12, 9):
        pol.setpoint = float(flow)
        offset = np.array([0.0, 0.02 - 0.3 * (flow - cfg.probe_flow)])
        pol.update_correction(_obs(pol._predicted + offset - obs.target_mouth[:2]))
    slope = pol.slope.slope
    assert -0.3 <= slope < -0.2
    pol.setpoint = cfg.working_flow
    pol.update_correction(_obs(valid=False))  # no reading: the aim still moves with the plan's flow
    assert pol.correction[1] == pytest.approx(pol.bias.bias[1] + slope * (cfg.working_flow - cfg.probe_flow))
    assert pol.correction[1] < 0.02 - 0.3 * (0.12 - cfg.probe_flow) + 0.005  # ahead of the last reading's landing
    off = VisualServoPourer(dataclasses.replace(cfg, flow_slope=False))  # the constant bias
    off.phase, off._predicted = "pour", pol._predicted
    off.setpoint = cfg.working_flow
    for _ in range(3):
        off.update_correction(_obs(pol._predicted + np.array([0.0, 0.02]) - obs.target_mouth[:2]))
    assert off.correction == pytest.approx([0.0, 0.02])  # whatever the flow


@pytest.mark.parametrize("phase", ["probe", "pour"])
@pytest.mark.parametrize("short_holds, beyond_holds", [(True, True), (True, False), (False, True), (False, False)])
def test_a_predicted_miss_holds_the_tilt_short_or_beyond(monkeypatch, phase, short_holds, beyond_holds):
    """Tilting back slows the exit and makes a sheet cling: the landing moves toward the source. So a stream that
    lands short of the mouth holds the tilt (``short_miss_holds``), and so does one landing beyond it
    (``beyond_miss_holds``: tilting back for it made the sheet cling, land short and restart as a trickle, a flip
    the servo chased); the aim moves the stream. Each off, that miss tilts back."""
    monkeypatch.setattr(ParsedObservation, "parse", classmethod(lambda cls, parsed: parsed))
    obs = _obs()
    mouth = obs.target_mouth[:2]

    def tilt_rate(landing_offset, flow: float = 0.1) -> float:
        pol = PoseOnlyPourer(PourerConfig(short_miss_holds=short_holds, beyond_miss_holds=beyond_holds))
        pol.phase, pol.wrist_confirmed, pol.setpoint = phase, True, 0.1
        pol.flow.rate = flow  # the wrist sees flow
        pol.predicted_landing = lambda o: mouth + np.asarray(landing_offset)  # type: ignore[method-assign]
        pol.flow.update = lambda reading: None  # type: ignore[method-assign]
        return float(pol.act(obs)[3])

    beyond, short = (0.0, -0.05), (0.0, 0.05)  # the stream leaves toward -y: beyond the mouth, or short of it
    assert (tilt_rate(beyond) == 0.0) if beyond_holds else (tilt_rate(beyond) < 0.0)
    assert (tilt_rate(short) == 0.0) if short_holds else (tilt_rate(short) < 0.0)
    assert tilt_rate((0.0, 0.0), flow=0.05) > 0.0  # on target, below the setpoint: the tilt opens
