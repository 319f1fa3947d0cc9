"""The pouring task's contract: reward, success and episode end as pure functions.

All amounts are fractions of the episode's initial liquid.
"""

from __future__ import annotations

SUCCESS_REQUEST_FRACTION = 0.9  # at least 90 % of the requested amount must be in the target
SUCCESS_MAX_SPILL = 0.03  # and at most 3 % of the liquid may have been spilled
SPILL_PENALTY = 2.0  # a spilled unit costs twice what a poured one earns
REWARD_SCALE = 10.0
UPRIGHT_TILT = 0.5  # rad (~29°): below this the source no longer pours


def pour_reward(delta_in_target: float, delta_spilled: float) -> float:
    """Liquid landing in the target this step minus (twice) the liquid spilled, scaled by 10."""
    return REWARD_SCALE * (delta_in_target - SPILL_PENALTY * delta_spilled)


def is_success(in_target: float, spilled: float, request: float) -> bool:
    """Poured into the target (≥ 90 % of the request) without spilling (≤ 3 %)."""
    return in_target >= SUCCESS_REQUEST_FRACTION * request and spilled <= SUCCESS_MAX_SPILL


MIN_POURED = 0.02  # a pour has happened once 2 % of the liquid has left the source


def pour_finished(in_source: float, in_flight: float, poured: float, tilt: float) -> bool:
    """The episode ends when nothing is in the air and either the source is empty, or a pour
    has happened and the source has been set back upright (one pour per episode)."""
    if in_flight > 0.0:
        return False
    return in_source <= 0.0 or (poured >= MIN_POURED and tilt < UPRIGHT_TILT)
