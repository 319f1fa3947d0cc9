"""Scripted pourers: open-loop pose-only (SAR-Net style) and closed-loop visual servo.

Both follow the same plan — carry the estimated lip above a pouring point next
to the estimated target mouth, tilt until liquid flows, keep a steady flow,
set the source back upright once the requested amount has left it — and parse
only the observation. They differ in how the pouring point is chosen:

* :class:`PoseOnlyPourer` predicts where the stream lands with a ballistic model
  from the *estimated* lip and never looks at the liquid, so its misses come
  from the pose stub's pose and size errors (the paper's Lin et al. baseline).
* :class:`VisualServoPourer` starts from the same prediction, then integrates
  the perceived ``liquid_distance`` into a correction of the pouring point,
  with the target's estimated velocity as feed-forward (the paper's PourIt!
  loop, with whatever perception the env has).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pourit_gym.robot import quaternion_to_matrix

GRAVITY = 9.81
MAX_EE_SPEED = 0.15
MAX_TILT_RATE = 1.2
CONTROL_DT = 0.1


@dataclass
class ParsedObservation:
    """The observation fields the scripted pourers use, named."""

    ee: np.ndarray
    tilt: float
    fill: float
    request: float
    source_center: np.ndarray
    source_axes: np.ndarray
    source_size: np.ndarray
    target_center: np.ndarray
    target_axes: np.ndarray
    target_size: np.ndarray
    target_velocity: np.ndarray
    distance: np.ndarray
    distance_valid: bool

    @classmethod
    def parse(cls, obs: dict[str, np.ndarray]) -> ParsedObservation:
        sp, tp = np.asarray(obs["source_pose"], float), np.asarray(obs["target_pose"], float)
        ld = np.asarray(obs["liquid_distance"], float)
        return cls(
            ee=np.asarray(obs["ee_position"], float),
            tilt=float(obs["tilt"][0]),
            fill=float(obs["source_fill"][0]),
            request=float(obs["pour_request"][0]),
            source_center=sp[:3],
            source_axes=quaternion_to_matrix(sp[3:]),
            source_size=np.asarray(obs["source_size"], float),
            target_center=tp[:3],
            target_axes=quaternion_to_matrix(tp[3:]),
            target_size=np.asarray(obs["target_size"], float),
            target_velocity=np.asarray(obs["target_velocity"], float),
            distance=ld[:2],
            distance_valid=bool(ld[2] > 0.5),
        )

    @property
    def target_mouth(self) -> np.ndarray:
        return self.target_center + self.target_axes[:, 1] * self.target_size[0] / 2

    def source_lip(self, mouth_fraction: float) -> np.ndarray:
        """Estimated lowest mouth point: top of the box along y, toward the spout along x."""
        r = mouth_fraction * self.source_size[1] / 2
        return self.source_center + self.source_axes[:, 1] * self.source_size[0] / 2 + self.source_axes[:, 0] * r


@dataclass
class PourerConfig:
    clearance: float = 0.08  # m: planned lip height above the target mouth
    exit_speed: float = 0.35  # m/s: the ballistic model's assumed exit speed
    mouth_fraction: float = 0.7  # estimated mouth radius as a fraction of the estimated half-width
    target_flow: float = 0.12  # fraction of the liquid per second
    position_gain: float = 2.0  # 1/s
    approach_tolerance: float = 0.01  # m
    stop_anticipation: float = 0.35  # s of flow still to come after the stop decision
    servo_gain: float = 0.2  # fraction of the perceived offset corrected per step
    servo_limit: float = 0.08  # m: largest correction of the pouring point
    servo_outlier: float = 0.08  # m: a perceived offset larger than this is a perception error, not a miss
    servo_window: int = 3  # the correction uses the median of the last this-many accepted readings


@dataclass
class PoseOnlyPourer:
    """Open-loop (in the liquid) pourer: pouring point from estimated poses and sizes only."""

    config: PourerConfig = field(default_factory=PourerConfig)

    def reset(self) -> None:
        self.phase = "approach"
        self._prev_fill: float | None = None
        self._rate = 0.0
        self.correction = np.zeros(2)
        self._readings: list[np.ndarray] = []

    def __post_init__(self) -> None:
        self.reset()

    # the one place the two pourers differ
    def update_correction(self, o: ParsedObservation) -> None:
        pass

    def ballistic_lead(self, o: ParsedObservation) -> float:
        """Horizontal travel (toward -y) of a stream leaving the lip at the assumed speed, down to the mouth.

        The model assumes a horizontal exit (as at tilts up to ~90°).
        """
        return self.config.exit_speed * np.sqrt(2 * self.config.clearance / GRAVITY)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        o = ParsedObservation.parse(obs)
        cfg = self.config
        if self._prev_fill is not None:
            self._rate = 0.6 * self._rate + 0.4 * max(self._prev_fill - o.fill, 0.0) / CONTROL_DT
        self._prev_fill = o.fill
        self.update_correction(o)

        mouth = o.target_mouth + o.target_velocity * 0.3  # feed-forward: where the mouth will be
        aim = mouth + np.array([0.0, self.ballistic_lead(o), cfg.clearance])
        aim[:2] -= self.correction
        lip = o.source_lip(cfg.mouth_fraction)
        error = aim - lip
        velocity = cfg.position_gain * error + o.target_velocity
        tilt_rate = 0.0
        poured = 1.0 - o.fill
        if self.phase == "approach":
            if np.linalg.norm(error) < cfg.approach_tolerance or o.tilt > 0.3:
                self.phase = "pour"
            tilt_rate = 0.5 if np.linalg.norm(error[:2]) < 0.03 else 0.0
        if self.phase == "pour":
            if poured + self._rate * cfg.stop_anticipation >= o.request:
                self.phase = "stop"
            else:
                tilt_rate = 0.6 if self._rate < 0.3 * cfg.target_flow else 2.0 * (cfg.target_flow - self._rate)
                tilt_rate = float(np.clip(tilt_rate, -0.2, 0.6))
        if self.phase == "stop":
            tilt_rate = -1.0
            if o.tilt < 0.2:
                velocity = np.array([0.0, 0.0, 0.0])
        action = np.concatenate([np.clip(velocity / MAX_EE_SPEED, -1, 1), [np.clip(tilt_rate / MAX_TILT_RATE, -1, 1)]])
        return action.astype(np.float32)


@dataclass
class VisualServoPourer(PoseOnlyPourer):
    """Closed-loop pourer: corrects the pouring point from the perceived liquid-to-target distance.

    A learned mask is wrong now and then (a false detection before the stream
    starts, a blob on an edge), so readings farther than ``servo_outlier`` from
    the mouth are dropped and the correction integrates the median of the last
    ``servo_window`` accepted ones: one bad frame cannot move the pouring point.
    """

    def update_correction(self, o: ParsedObservation) -> None:
        if self.phase != "pour" or not o.distance_valid:
            return
        cfg = self.config
        if not np.all(np.isfinite(o.distance)) or np.linalg.norm(o.distance) > cfg.servo_outlier:
            return
        self._readings = (self._readings + [o.distance])[-cfg.servo_window:]
        reading = np.median(np.stack(self._readings), axis=0)
        self.correction = np.clip(self.correction + cfg.servo_gain * reading, -cfg.servo_limit, cfg.servo_limit)
