"""Scripted pourers: open-loop pose-only (SAR-Net style) and closed-loop visual servo.

Both run one pouring plan and parse only the observation:

1. **approach**: carry the estimated lip above the pouring point — the
   estimated target mouth, moved back by the stream's predicted travel (a
   horizontal exit at a nominal speed from the estimated lip) — tilting quickly
   to ``pre_tilt`` once near it (no preset source pours before that);
2. **search**: tilt slowly until the wrist reports flow — the onset is found,
   not predicted, so it never starts with a burst;
3. **probe**: hold a small flow while aiming;
4. **pour**: ramp to the working flow once aimed, holding the ramp while the
   predicted miss is large and tilting back if the stream would spill;
5. **stop**: set the source upright when the requested amount (and what is still
   to come) has left it, or at the time limit.

The flow is regulated on :class:`~policies.flow_estimate.WristFlowEstimator`'s
rate. They differ only in where they aim:

* :class:`PoseOnlyPourer` trusts the model and never looks at the liquid: its
  misses come from what the model cannot know — the episode's exit speed and
  angle, the teapot effect, the source's size error (the paper's Lin et al.
  baseline).
* :class:`VisualServoPourer` estimates the model's bias from the perceived
  ``liquid_distance`` (:class:`~policies.landing.LandingBiasEstimator`), each
  reading weighted by perception's confidence and by a physics corridor, and
  how the landing moves with the flow (:class:`~policies.landing.FlowSlopeEstimator`),
  and aims with both for the flow it is about to pour (the paper's PourIt! loop,
  with whatever perception the env has). Without readings it is the pose-only
  pourer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pourit_gym.control import DEFAULT_CONTROL_HZ, MAX_EE_SPEED, MAX_TILT_RATE

from .flow_estimate import WristFlowEstimator
from .landing import FlowSlopeEstimator, LandingBiasEstimator, ballistic_lead
from .observation import ParsedObservation


@dataclass
class PourerConfig:
    """The pourers' settings. Every default was chosen on the ``"validation"`` scene (seeds 1000–1059) — those for
    small mouths (the lip's clearance, the landing as a function of the flow) on ``"narrow_validation"`` (seeds from
    3000), and checked on ``"validation"`` — never on the scenes and seeds the README's tables report
    (docs/evaluation.md); ``python -m benchmarks.pouring_success --scene validation --seed 1000`` re-runs that check."""

    control_hz: float = DEFAULT_CONTROL_HZ  # the env's control rate (``env.unwrapped.control_hz``): rates use it
    clearance: float = 0.08  # m: planned lip height above the target mouth (a wide one: see below)
    # over a small mouth the lip comes lower, to ``clearance_per_radius`` estimated mouth radii but not below
    # ``min_clearance``: the landing's spread (the exit speed's and the lip's errors, carried along a fall that
    # grows as the square root of the drop) must fit inside it (chosen on narrow_validation; the wide scenes' mouths
    # are 4 cm or more and keep ``clearance``, but for seen's vase, unseen's beaker and teapot body, and validation's
    # pint glass, whose estimate can fall below 4 cm by the stub's size error)
    clearance_per_radius: float = 2.0
    min_clearance: float = 0.05  # m
    exit_speed: float = 0.35  # m/s: the model's nominal exit speed (the episode's own is hidden)
    mouth_fraction: float = 0.7  # estimated mouth radius as a fraction of the estimated half-width
    position_gain: float = 3.5  # 1/s
    approach_tolerance: float = 0.01  # m
    # rad: reached quickly once near the pouring point (no preset source pours before 0.9); the slow search covers
    # the rest, so a source whose onset comes early (a glugging cruet, a full bottle) starts with a trickle, not a
    # burst (0.75 chosen on narrow_validation over 450 episodes: 83.6 -> 87.1 % with the true distance; was 0.85)
    pre_tilt: float = 0.75
    pre_tilt_rate: float = 1.0  # rad/s on the way to ``pre_tilt``
    pre_tilt_distance: float = 0.08  # m from the pouring point (horizontally) where the pre-tilt may start
    stop_tilt_rate: float = 1.2  # rad/s when setting the source upright
    search_rate: float = 0.14  # rad/s while waiting for the wrist to report flow
    spill_tilt_back: float = 0.2  # rad/s: how fast the source tilts back for an onset miss (and for a predicted one,
    # with ``short_miss_holds`` / ``beyond_miss_holds`` off)
    probe_flow: float = 0.04  # fraction/s held while aiming
    working_flow: float = 0.18  # fraction/s
    probe_time: float = 0.8  # s at the probe flow before ramping up (the servo too: it does not wait for readings)
    ramp_rate: float = 0.12  # fraction/s per s
    ramp_lead: float = 0.06  # fraction/s: how far the ramped setpoint may run ahead of the measured flow
    flow_gain: float = 1.5  # rad/s of tilt rate per fraction/s of flow error
    max_pour_tilt_rate: float = 0.4  # rad/s while regulating the flow
    hold_miss: float = 0.35  # fraction of the mouth radius: a larger predicted miss holds the ramp
    spill_miss: float = 1.0  # fraction of the mouth radius: a larger predicted miss is one (it holds the tilt; the
    # onset rule's first sight of one tilts back)
    stop_anticipation: float = 0.35  # s of flow still to come after the stop decision
    stop_margin: float = 0.03  # fraction poured beyond the request: a short pour fails, a slightly long one does not
    fill_window: int = 5  # wrist readings in the flow estimate the tilt regulates
    stop_window: int = 10  # wrist readings in the poured estimate the stop decision reads
    time_limit: float = 17.0  # s: set the source upright by then, whatever has been poured
    feed_forward: float = 0.3  # s: aim where the moving mouth will be
    # the servo's bias filter and what it accepts
    bias_gain: float = 0.35
    bias_gate: float = 0.025  # m
    bias_init_readings: int = 2  # the estimate starts from the weighted median of this many readings
    min_weight: float = 0.5  # readings weighted less are ignored (on validation 0.5 beats 0.2 for learned masks)
    confirm_confidence: float = 0.5  # a reading this confident (in the corridor) holds the search's tilt
    confirm_readings: int = 2  # and this many in a row confirm the flow as the wrist would
    wrist_confirm_time: float = 1.0  # s: a flow perception confirmed that the wrist has not seen by then was not one
    onset_tilt_back: bool = True  # before a bias estimate exists, a confident reading outside the mouth starts it
    # what keeps a wrong perception from doing harm (chosen on validation): readings that contradict the wrist or
    # jump are not followed
    onset_readings: int = 1  # consistent confident readings in a row before an onset miss tilts back
    consistency_gate: float = 0.03  # m: consecutive confident crossings farther apart are not one stream
    hold_unconfirmed: bool = True  # a flow only perception has seen holds the tilt (no regulation up on it)
    wrist_recent: float = 1.0  # s: perception alone tilts back for a miss only this soon after the wrist saw flow
    refute_visual_start: bool = True  # an onset miss the wrist does not confirm in wrist_confirm_time is undone
    dry_reading_limit: float = 0.5  # s of confident readings in the approach and search, before the wrist saw any
    # flow: beyond it, perception is wrong in this episode (a mask on a glass edge, a full source) and the servo
    # pours blind
    # s: the dry count's time constant (0: it never decays). A blob that comes and goes on a glass neck over a long
    # search added up without decay, and its readings in the first tenths of a second of the real flow (before the
    # wrist confirmed it) tipped the count over: blind just as the pour began. With 2 s a phantom on every frame
    # passes the limit at the same (sixth) reading as without (narrow_validation 3000-3059, PourIt!: 1 pour won,
    # none lost; docs/controller.md)
    dry_reading_decay: float = 2.0
    # the corridor spans what the hidden physics and the pose stub's errors allow: a stream that clung lands below
    # the lip, and the estimated lip itself can be centimetres off along the pour (the source's size error)
    corridor_behind: float = 0.08  # m: a crossing farther behind the estimated lip (toward the source) is not liquid
    corridor_beyond: float = 0.07  # m: nor one farther beyond the farthest landing of a fast exit
    corridor_side: float = 0.04  # m: nor one farther to the side of the pouring plane
    # the landing as a function of the flow: a sheet that clings at the probe flow separates as the flow grows (the
    # teapot effect), moving the landing by centimetres, which decides a pour into a 5 cm mouth (both chosen on
    # narrow_validation, seeds 3000-3029: the true distance 83.3 -> 87.8 %; on validation, seeds 1000-1029, 97.8 ->
    # 95.6 %, two pours of 90, and the pose-only pourer unchanged on both; docs/controller.md)
    short_miss_holds: bool = True  # a stream landing short of the mouth holds the tilt: tilting back would slow the
    # exit and make the sheet cling, landing it shorter still
    # and one landing beyond it holds the tilt too (the aim alone moves the stream): tilting back slowed the exit, the
    # sheet clung and landed short, the flow stopped and restarted as a trickle, and the servo chased a landing that
    # flipped between beyond and short (chosen on narrow_validation, seeds 3000-3149: the true distance 92.2 -> 96.0 %,
    # 23 won / 6 lost; docs/experiments.md). Only the onset rule still tilts back for a miss (``onset_tilt_back``)
    beyond_miss_holds: bool = True
    flow_slope: bool = True  # the servo fits how the landing moves with the plan's flow and aims for the flow to come
    flow_slope_ridge: float = 5e-4  # the fit's pull toward no slope while the flows have not spread
    flow_slope_max: float = 0.6  # m per fraction/s: the steepest slope believed

    def __post_init__(self) -> None:
        if not 1.0 <= self.control_hz <= 60.0:
            raise ValueError(f"PourerConfig.control_hz must be in [1, 60] Hz, got {self.control_hz!r}")
        if not 0.0 < self.min_clearance <= self.clearance:
            raise ValueError(f"PourerConfig needs 0 < min_clearance <= clearance, got min_clearance="
                             f"{self.min_clearance!r}, clearance={self.clearance!r}")
        if not (np.isfinite(self.dry_reading_decay) and self.dry_reading_decay >= 0.0):
            raise ValueError(f"PourerConfig.dry_reading_decay must be a finite number of seconds >= 0 (0: no decay), "
                             f"got {self.dry_reading_decay!r}")
        if not self.clearance_per_radius >= 0.0:
            raise ValueError(f"PourerConfig.clearance_per_radius must be >= 0, got {self.clearance_per_radius!r}")


def miss_radius(observation: ParsedObservation) -> float:
    """The mouth radius that misses are measured in (m): the estimated inner radius at the mouth (not the box's:
    a necked jar's box is twice its mouth, and a stream landing outside the neck would count as inside), at least
    1 cm, so that a size estimate near zero does not make every landing a miss."""
    return max(observation.target_mouth_radius, 0.01)


def planned_clearance(config: PourerConfig, observation: ParsedObservation) -> float:
    """The lip's planned height above the target mouth (m): ``clearance`` over a wide mouth, lower over a small
    one (``clearance_per_radius`` estimated radii, at least ``min_clearance``)."""
    return float(np.clip(config.clearance_per_radius * miss_radius(observation), config.min_clearance,
                         config.clearance))


@dataclass
class PoseOnlyPourer:
    """Open-loop (in the liquid) pourer: pouring point from estimated poses and sizes only."""

    config: PourerConfig = field(default_factory=PourerConfig)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.phase = "approach"
        self.time = 0.0
        self.phase_time = 0.0
        self.flow = WristFlowEstimator(self.config.fill_window, self.control_dt)
        self.poured = WristFlowEstimator(self.config.stop_window, self.control_dt)  # slower, quieter
        self.setpoint = 0.0  # the flow being held (fraction/s)
        self.correction = np.zeros(2)  # the aim's shift (m): the servo's estimate of the model's bias
        self.wrist_confirmed = False  # whether the wrist has seen the flow (perception alone may have confirmed it)
        self.since_wrist_flow = np.inf  # s since the wrist's rate last showed flow
        self._predicted: np.ndarray | None = None  # landing the model predicted at the previous step

    @property
    def control_dt(self) -> float:
        return 1.0 / self.config.control_hz

    # --- what the servo overrides -----------------------------------------------------------
    def update_correction(self, observation: ParsedObservation) -> None:
        """Pose-only: the model is trusted as it is."""

    def aimed(self) -> bool:
        """Whether the plan may leave the probe flow: the wrist has seen it (a flow only perception has seen may be
        a false stream) for ``probe_time``. The servo does not wait longer for its first readings: the probe flow is
        a trickle that perception often cannot see (nor can the true particles' distance: too few in flight), and
        where it lands outside the mouth it spills while the servo waits — on validation (seeds 1000–1029, PourIt!)
        waiting up to 2.5 s for an estimate made pours fail that the pose-only pourer got right."""
        return self.wrist_confirmed and self.phase_time >= self.config.probe_time

    def sees_stream(self) -> bool:
        """Whether the current reading shows a stream (pose-only: never); the search holds its tilt meanwhile."""
        return False

    def begin_search(self) -> None:
        """Called once, as the search for the onset begins (pose-only: nothing to do)."""

    def stream_confirmed(self) -> bool:
        """Whether perception alone has confirmed the flow (pose-only: never; it waits for the wrist)."""
        return False

    def visual_onset_refuted(self) -> None:
        """The wrist never saw the flow that perception confirmed: it was a false stream (pose-only: never called)."""

    def sees_onset_miss(self) -> bool:
        """Whether this step's reading shows the first of the stream landing outside the mouth (pose-only: never)."""
        return False

    def visual_start_refuted(self) -> bool:
        """Whether an estimate perception alone started in the search has gone unconfirmed by the wrist too long
        (pose-only: never)."""
        return False

    # --- the model -------------------------------------------------------------------------
    def predicted_landing(self, observation: ParsedObservation) -> np.ndarray:
        """Where the model says liquid leaving the estimated lip now crosses the mouth's height (x, y)."""
        lip = observation.source_lip(self.config.mouth_fraction)
        drop = lip[2] - observation.target_mouth[2]
        return lip[:2] + np.array([0.0, -ballistic_lead(self.config.exit_speed, drop)])

    def _set_phase(self, phase: str) -> None:
        if phase != self.phase:
            self.phase, self.phase_time = phase, 0.0

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        parsed = ParsedObservation.parse(obs)
        cfg, dt = self.config, self.control_dt
        self.flow.update(parsed.fill)
        self.poured.update(parsed.fill)
        self.update_correction(parsed)
        self._predicted = self.predicted_landing(parsed)

        mouth = parsed.target_mouth + parsed.target_velocity * cfg.feed_forward
        clearance = planned_clearance(cfg, parsed)
        lead = ballistic_lead(cfg.exit_speed, clearance)
        aim = mouth + np.array([0.0, lead, clearance])
        aim[:2] -= self.correction
        lip = parsed.source_lip(cfg.mouth_fraction)
        error = aim - lip
        velocity = cfg.position_gain * error + parsed.target_velocity
        landing_offset = self._predicted + self.correction - parsed.target_mouth[:2]  # the aim's landing - mouth
        miss = float(np.linalg.norm(landing_offset))
        radius = miss_radius(parsed)
        rate = self.flow.rate
        self.since_wrist_flow = 0.0 if rate > 0.005 else self.since_wrist_flow + dt

        tilt_rate = 0.0
        if self.phase == "approach":
            near = np.linalg.norm(error[:2]) < cfg.pre_tilt_distance
            if near and parsed.tilt < cfg.pre_tilt:
                tilt_rate = cfg.pre_tilt_rate
            if near and parsed.tilt >= cfg.pre_tilt - 0.02 and np.linalg.norm(error) < 3 * cfg.approach_tolerance:
                self._set_phase("search")
                self.flow.watch()
                self.begin_search()
        onset_miss = self.sees_onset_miss()
        if self.phase == "search":
            tilt_rate = 0.0 if self.sees_stream() else cfg.search_rate
            if onset_miss:
                tilt_rate = -cfg.spill_tilt_back
            self.wrist_confirmed = self.flow.flow_confirmed()
            if self.wrist_confirmed or self.stream_confirmed():
                self._set_phase("probe")
                self.setpoint = cfg.probe_flow
        elif self.phase == "probe" and not self.wrist_confirmed:
            # perception confirmed the flow: the wrist must agree soon, or it was a false stream
            self.wrist_confirmed = self.flow.flow_confirmed()
            if not self.wrist_confirmed and self.phase_time >= cfg.wrist_confirm_time:
                self.visual_onset_refuted()
                self._set_phase("search")
                self.setpoint = 0.0
        if self.phase == "search" and self.visual_start_refuted():
            self.visual_onset_refuted()
        if self.phase in ("probe", "pour"):
            if self.phase == "probe" and self.aimed():
                self._set_phase("pour")
            if self.phase == "pour" and miss < cfg.hold_miss * radius:
                # ramp from the flow that runs now, not from a setpoint the flow never reached (after a tilt-back):
                # the stream's regime (clinging, separated) then changes slowly enough for the servo to follow it
                start = max(min(self.setpoint, rate + cfg.ramp_lead), cfg.probe_flow)
                self.setpoint = min(start + cfg.ramp_rate * dt, cfg.working_flow)
            if onset_miss:  # seen, not yet measured by the (lagging) wrist: stop it now
                tilt_rate = -cfg.spill_tilt_back
            elif miss > cfg.spill_miss * radius:  # the stream would miss: the aim moves it
                short = landing_offset[1] > 0.0  # toward the source (the pour is -y)
                if cfg.short_miss_holds if short else cfg.beyond_miss_holds:
                    tilt_rate = 0.0  # the tilt holds
                else:  # stop it while the aim moves (if there is a stream: the wrist or perception sees one; the
                    # wrist lags, but a stream perception alone reports long after the wrist last saw flow is not
                    # followed)
                    seen = self.sees_stream() and (cfg.wrist_recent <= 0 or self.since_wrist_flow <= cfg.wrist_recent)
                    tilt_rate = -cfg.spill_tilt_back if rate > 0.005 or seen else 0.0
            else:
                tilt_rate = float(np.clip(cfg.flow_gain * (self.setpoint - rate), -cfg.max_pour_tilt_rate,
                                          cfg.max_pour_tilt_rate))
                if cfg.hold_unconfirmed and not self.wrist_confirmed:
                    tilt_rate = min(tilt_rate, 0.0)  # perception's flow, not yet the wrist's: hold, do not open
            # the commanded flow is what is still to come (a glugging or lagging rate estimate is not)
            if self.poured.poured + self.setpoint * cfg.stop_anticipation >= parsed.request + cfg.stop_margin:
                self._set_phase("stop")
        if self.phase != "stop" and self.time >= cfg.time_limit:
            self._set_phase("stop")
        if self.phase == "stop":
            tilt_rate = -cfg.stop_tilt_rate
            if parsed.tilt < 0.2:
                velocity = np.zeros(3)
        self.time += dt
        self.phase_time += dt
        action = np.concatenate([np.clip(velocity / MAX_EE_SPEED, -1, 1), [np.clip(tilt_rate / MAX_TILT_RATE, -1, 1)]])
        return action.astype(np.float32)


@dataclass
class VisualServoPourer(PoseOnlyPourer):
    """Closed-loop pourer: estimates where the stream lands from the perceived liquid-to-target distance.

    A reading counts once the wrist has confirmed the flow. Its bias — the
    perceived crossing minus the landing the model predicted one step earlier,
    when that liquid left the lip — is weighted by perception's confidence and
    by a physics corridor (from just behind the lip to just beyond the farthest
    landing a real exit speed gives, close to the pouring plane); a reading
    outside it is a false blob, not a miss. Before any estimate exists, the first
    confident reading of a stream landing outside the mouth starts it and tilts
    back at once (:meth:`_starts_on_onset_miss`). Without readings the servo is
    the pose-only pourer. Each camera frame's reading counts once: between
    frames (``distance_age`` > 0) the observation repeats it, and it is skipped.
    """

    def reset(self) -> None:
        super().reset()
        cfg = self.config
        self.bias = LandingBiasEstimator(init_readings=cfg.bias_init_readings, gain=cfg.bias_gain, gate=cfg.bias_gate)
        self.slope = FlowSlopeEstimator(ridge=cfg.flow_slope_ridge, max_slope=cfg.flow_slope_max)
        self._seen = 0  # consecutive confident readings in the corridor
        self._held: tuple[np.ndarray, float] | None = None  # a reading seen before the flow was confirmed
        self._trust_visual_onset = True  # until perception confirms a flow the wrist never sees
        self._onset_miss = False  # this step's reading started the estimate on a stream landing outside the mouth
        self._last_crossing: np.ndarray | None = None  # the previous confident reading's crossing (x, y)
        self._visual_start: float | None = None  # when perception alone started the estimate (s), until the wrist
        self._dry_seen = 0.0  # s of confident readings while the wrist had seen no flow
        self._steps_since_reading = 1  # control steps since the previous new reading came
        self.blind = False  # perception contradicted the wrist too long: no reading is followed in this episode

    def _weight(self, observation: ParsedObservation) -> float:
        """The reading's weight: perception's confidence, zero outside the physics corridor or when invalid."""
        if not observation.distance_valid or self._predicted is None or not np.all(np.isfinite(observation.distance)):
            return 0.0
        crossing = observation.target_mouth[:2] + observation.distance
        return observation.distance_confidence * self.corridor_weight(crossing, self._predicted, observation)

    def sees_stream(self) -> bool:
        return self._trust_visual_onset and self._seen > 0

    def begin_search(self) -> None:
        """The pre-tilt is over and the search for the onset begins: a stream perception saw while the source was
        still tilting toward ``pre_tilt`` (before the wrist watches for flow; no source of the training scenes pours
        that early, though novel_probe's glass shapes can) confirms nothing, so the count of consistent readings
        starts again here. Its readings did count as dry ones: such a stream, still seen in the search while the
        wrist sees no flow, blinds the servo by ``dry_reading_limit`` — instead of being confirmed in the search's
        first step, and then by a false wrist onset. (No reading is held yet: only the search holds one.)"""
        self._seen, self._last_crossing = 0, None

    def visual_onset_refuted(self) -> None:
        """Forget what the false stream taught, and leave the onset to the wrist for the rest of the episode."""
        self._trust_visual_onset = False
        self.bias.reset()
        self.slope.reset()
        self.correction = np.zeros(2)
        self._seen, self._held, self._visual_start = 0, None, None

    def stream_confirmed(self) -> bool:
        return self._trust_visual_onset and self._seen >= self.config.confirm_readings

    def visual_start_refuted(self) -> bool:
        if not self.config.refute_visual_start or self._visual_start is None:
            return False
        if self.wrist_confirmed or self.flow.flow_confirmed():
            return False
        return self.time - self._visual_start >= self.config.wrist_confirm_time

    def sees_onset_miss(self) -> bool:
        return self._onset_miss

    def _starts_on_onset_miss(self, observation: ParsedObservation, weight: float) -> bool:
        """Whether this reading is the first sight of a stream landing outside the mouth, before any estimate.

        The first drops land blind (the model's bias is unknown until readings arrive), and what leaves the lip
        before the servo reacts is spilled. Waiting for the usual start — two readings, the wrist's confirmation
        — costs a few tenths of a second of flow, and once the flow is cut back the thinner stream is often seen
        less confidently, so the second reading may be late: the stream trickles outside meanwhile. So one
        confident reading in the corridor that crosses farther than ``spill_miss`` mouth radii from the mouth
        starts the estimate and stops the flow at once; after that, the estimate's gate decides (a single
        reading no longer can) and a wrong start is undone as any changed stream is (two consistent rejections).
        """
        cfg = self.config
        if not cfg.onset_tilt_back or self.bias.initialized or not self._trust_visual_onset:
            return False
        if self.phase not in ("search", "probe", "pour") or weight < cfg.confirm_confidence:
            return False
        if self._seen < cfg.onset_readings:
            return False
        return float(np.linalg.norm(observation.distance)) > cfg.spill_miss * miss_radius(observation)

    def _count_consistent(self, observation: ParsedObservation, weight: float) -> None:
        """Count consecutive confident readings of one stream: a crossing that jumps more than
        ``consistency_gate`` from the previous confident one starts the count again (a stream moves by
        millimetres a step; a blob on an edge or a rim appears somewhere else)."""
        if weight < self.config.confirm_confidence:
            self._seen, self._last_crossing = 0, None
            return
        crossing = observation.target_mouth[:2] + observation.distance
        jumped = self._last_crossing is not None and np.linalg.norm(crossing - self._last_crossing) > \
            self.config.consistency_gate
        self._seen = 1 if jumped else self._seen + 1
        self._last_crossing = crossing

    def corridor_weight(self, crossing: np.ndarray, predicted: np.ndarray, observation: ParsedObservation) -> float:
        """1 if ``crossing`` (x, y) is where liquid from the lip can be, else 0."""
        cfg = self.config
        lip = observation.source_lip(cfg.mouth_fraction)[:2]
        along_dir = predicted - lip
        reach = float(np.linalg.norm(along_dir))
        along_dir = along_dir / reach if reach > 1e-6 else np.array([0.0, -1.0])
        rel = crossing - lip
        along = float(rel @ along_dir)
        side = abs(float(rel @ np.array([-along_dir[1], along_dir[0]])))
        farthest = 1.6 * reach  # an exit speed up to ~1.6× the nominal one
        return float(-cfg.corridor_behind <= along <= farthest + cfg.corridor_beyond and side <= cfg.corridor_side)

    def update_correction(self, observation: ParsedObservation) -> None:
        self._read(observation)
        self._aim_with_bias()  # every step: with the flow slope the plan's flow, and the landing, move between readings

    def _read(self, observation: ParsedObservation) -> None:
        """Fold this step's reading, if any, into the estimate."""
        if observation.distance_age > 0.5 * self.control_dt:
            # between camera frames the observation repeats the last frame's reading: it was counted when it came
            self._onset_miss = False
            self._steps_since_reading += 1
            return
        # the time this reading stands for: the steps since the previous one (the camera's period)
        since, self._steps_since_reading = self._steps_since_reading * self.control_dt, 1
        weight = 0.0 if self.blind else self._weight(observation)
        # (before the onset only: once perception confirmed a flow the wrist has not seen, wrist_confirm_time
        # refutes it or the wrist confirms it; a trickle the wrist is slow to see must not blind true readings)
        dry = weight >= self.config.confirm_confidence and not self.wrist_confirmed
        if self.config.dry_reading_decay > 0 and not self.wrist_confirmed:
            self._dry_seen *= float(np.exp(-since / self.config.dry_reading_decay))
        if dry and self.phase in ("approach", "search"):
            self._dry_seen += since
            if self._dry_seen > self.config.dry_reading_limit:
                self.visual_onset_refuted()
                self.blind, weight = True, 0.0
        self._count_consistent(observation, weight)
        if self.wrist_confirmed:
            self._visual_start = None
        self._onset_miss = self._starts_on_onset_miss(observation, weight)
        if self._onset_miss:
            self._held = None
            if not self.wrist_confirmed:
                self._visual_start = self.time
            reading = observation.target_mouth[:2] + observation.distance - self._predicted
            self.bias.start(self._at_reference_flow(reading, 1.0))
            return
        if self.phase == "search":
            # the flow is not confirmed yet: keep a confident reading, use it once it is (by the next one, or the
            # wrist); a less confident one does not count before then
            if weight >= self.config.confirm_confidence:
                self._held = (observation.target_mouth[:2] + observation.distance - self._predicted, weight)
            if not self.stream_confirmed():
                return
        if self.phase not in ("probe", "pour", "search") or weight < self.config.min_weight:
            return
        if self._held is not None:
            held, held_weight = self._held
            self._held = None
            if self.phase != "search":  # the wrist confirmed it: the held reading counts too
                self.bias.update(self._at_reference_flow(held, held_weight), min(held_weight, 1.0))
        crossing = observation.target_mouth[:2] + observation.distance
        self.bias.update(self._at_reference_flow(crossing - self._predicted, weight), min(weight, 1.0))

    def _flow(self) -> float:
        """The flow the plan holds now (fraction/s): the setpoint, at least the probe flow."""
        return max(self.setpoint, self.config.probe_flow)

    def _at_reference_flow(self, reading: np.ndarray, weight: float) -> np.ndarray:
        """A bias reading moved to the probe flow along the pour (the y axis) by the fitted slope."""
        if not self.config.flow_slope:
            return reading
        flow = self._flow()
        self.slope.update(flow, float(reading[1]), min(weight, 1.0))
        out = np.array(reading, dtype=float)
        out[1] -= self.slope.slope * (flow - self.config.probe_flow)
        return out

    def _aim_with_bias(self) -> None:
        """Aim where the estimate says the stream lands (at the flow the plan holds now)."""
        if self.bias.initialized:
            self.correction = self.bias.bias.copy()
            if self.config.flow_slope:
                self.correction[1] += self.slope.slope * (self._flow() - self.config.probe_flow)
