"""Why an episode failed, from the simulator's truth (for the benchmark's breakdown; no policy sees this).

Each step of an episode, :class:`FailureTracker` reads what the simulator knows —
the true lip (from the liquid model), the pose stub's estimate of it, the true
crossing of the stream at the mouth's height (from the true particles, two in the
air being enough: the first second of a pour is a trickle), the spilled fraction,
the mouth's path — and :meth:`FailureTracker.cause` names the first of these that explains a
failure:

* ``time-out``: the episode hit the time limit;
* ``short pour``: nothing much spilled, but less than 90 % of the request reached the target;
* ``onset spill``: at least half the spill happened in the first second of flow;
* ``target motion``: the mouth moved farther than its radius during the pour while the
  landing itself was within half a radius of the aim;
* ``pose error`` / ``stream-model error``: whichever is larger along the pour during
  the first 1.5 s of flow — the estimated lip's offset from the true lip (the pose
  stub's size and position errors), or the true landing's offset from where the
  pourers' nominal ballistic model puts it from the *true* lip (the hidden exit
  speed and angle and the teapot effect).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from perception.geometry.lifting import liquid_to_target_distance
from pourit_gym.task import SUCCESS_MAX_SPILL

from .landing import ballistic_lead
from .observation import estimated_lip
from .scripted import PourerConfig

CAUSES = ("time-out", "short pour", "onset spill", "target motion", "pose error", "stream-model error")
ONSET_S = 1.0
EARLY_S = 1.5


@dataclass
class FailureTracker:
    model: PourerConfig = field(default_factory=PourerConfig)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.flow_start: float | None = None
        self.onset_spill = 0.0
        self.lip_errors: list[float] = []
        self.model_errors: list[float] = []
        self.mouth_start: np.ndarray | None = None
        self.mouth_travel = 0.0
        self.mouth_radius = 0.0

    def observe(self, env, info: dict) -> None:
        """Record one step (``env`` is the unwrapped :class:`~pourit_gym.env.PourEnv`)."""
        time = float(info["time"])
        mouth = env.true_target_mouth()
        self.mouth_radius = env.episode.target.mouth_radius
        if self.flow_start is None and info["in_flight"] > 0:
            self.flow_start, self.mouth_start = time, mouth.copy()
        if self.flow_start is None:
            return
        self.mouth_travel = max(self.mouth_travel, float(np.linalg.norm(mouth[:2] - self.mouth_start[:2])))
        if time - self.flow_start <= ONSET_S:
            self.onset_spill = float(info["spilled"])
        if time - self.flow_start > EARLY_S or info["in_flight"] <= 0:
            return
        # the true particles' crossing, from as few as two in the air: the early stream is a thin trickle, which
        # ``info["true_distance"]`` (the camera-like reading, five points at least) does not report
        crossing, valid = liquid_to_target_distance(env.liquid.flying_positions(), mouth, min_points=2)
        src_pos, src_R = env.world.robot.held_pose()
        _, true_lip, _, _ = env.liquid.spout(src_pos, src_R)
        est = env.pose_estimates()["source"]
        est_lip = estimated_lip(est.position, est.rotation, est.size, self.model.mouth_fraction)
        self.lip_errors.append(float(est_lip[1] - true_lip[1]))  # along the pour (world y)
        if valid:
            lead = ballistic_lead(self.model.exit_speed, true_lip[2] - mouth[2])
            modelled = true_lip[:2] + np.array([0.0, -lead])
            self.model_errors.append(float((mouth[:2] + crossing)[1] - modelled[1]))

    def diagnostics(self) -> dict[str, float]:
        med = lambda v: float(np.median(v)) if v else float("nan")  # noqa: E731
        return {"onset_spill": round(self.onset_spill, 4), "lip_error_cm": round(100 * med(self.lip_errors), 2),
                "model_error_cm": round(100 * med(self.model_errors), 2),
                "mouth_travel_cm": round(100 * self.mouth_travel, 2)}

    def cause(self, info: dict, truncated: bool) -> str:
        """The failure's cause, or ``""`` for a success."""
        if info["is_success"]:
            return ""
        if truncated:
            return "time-out"
        spilled = float(info["spilled"])
        if spilled <= SUCCESS_MAX_SPILL:  # not a success without a spill: too little reached the target
            return "short pour"
        if self.onset_spill >= 0.5 * spilled:
            return "onset spill"
        lip = abs(np.median(self.lip_errors)) if self.lip_errors else 0.0
        model = abs(np.median(self.model_errors)) if self.model_errors else 0.0
        if self.mouth_travel > self.mouth_radius and abs(lip - model) < 0.5 * self.mouth_radius and max(
                lip, model) < 0.5 * self.mouth_radius:
            return "target motion"
        return "pose error" if lip >= model else "stream-model error"
