"""What an action commands: the action scales, the workspace, the tilt limits, the control rate and the camera's
period in control steps.

Pure numpy, so that a policy can read the scales it must respect without
importing the simulator (:mod:`policies.scripted` does).
"""

from __future__ import annotations

import numbers

import numpy as np

TABLE_HEIGHT = 0.0  # m: the table top, the workspace's floor reference
MAX_EE_SPEED = 0.15  # m/s at |action| = 1
MAX_TILT_RATE = 1.2  # rad/s at |action| = 1
TILT_LIMITS = (-0.3, 2.4)  # rad
WORKSPACE_LOW = np.array([0.3, -0.35, TABLE_HEIGHT + 0.1])
WORKSPACE_HIGH = np.array([0.8, 0.45, 0.6])
DEFAULT_CONTROL_HZ = 10.0  # the paper's closed-loop rate
DEFAULT_PHYSICS_HZ = 120.0


def perception_period(control_hz: float, perception_hz: float) -> int:
    """Control steps per camera frame: ``control_hz / perception_hz``, which must be a whole number >= 1.
    ``control_hz`` is the caller's, already checked (the env checks it with its other rates)."""
    if not (isinstance(perception_hz, numbers.Real) and not isinstance(perception_hz, (bool, np.bool_))
            and np.isfinite(perception_hz) and perception_hz > 0):
        raise ValueError(f"perception_hz must be a positive finite number (Hz), got {perception_hz!r}")
    ratio = float(control_hz) / float(perception_hz)
    period = int(round(ratio))
    if period < 1 or abs(ratio - period) > 1e-6:
        raise ValueError(f"perception_hz must divide control_hz ({control_hz!r} Hz) a whole number of times "
                         f"(a frame every 1, 2, 3, ... control steps), got {perception_hz!r}")
    return period


def check_action(action) -> np.ndarray:
    """The action as a (4,) float64 array clipped to [-1, 1]; a wrong shape or a non-finite value raises."""
    if action is None:  # np.asarray(None, float) is a NaN scalar: say what was passed, not "array(nan)"
        raise ValueError("action must be a (4,) array of numbers in [-1, 1], got None")
    try:
        action = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action must be a (4,) array of numbers in [-1, 1], got {action!r}") from exc
    if action.shape != (4,):
        raise ValueError(f"action must have shape (4,), got {action.shape}: {action!r}")
    if not np.all(np.isfinite(action)):
        raise ValueError(f"action must be finite, got {action!r}")
    return np.clip(action, -1.0, 1.0)


def integrate_action(
    ee_command: np.ndarray, tilt_command: float, action: np.ndarray, dt: float
) -> tuple[np.ndarray, float]:
    """The next commanded gripper position (clipped to the workspace) and tilt (clipped to its limits)."""
    ee = np.clip(ee_command + action[:3] * MAX_EE_SPEED * dt, WORKSPACE_LOW, WORKSPACE_HIGH)
    tilt = float(np.clip(tilt_command + action[3] * MAX_TILT_RATE * dt, *TILT_LIMITS))
    return ee, tilt
