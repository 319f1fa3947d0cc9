"""Where the stream lands: the pourers' ballistic model and the servo's estimate of that model's bias.

The model — a horizontal exit at a nominal speed from the estimated lip — is
wrong in every episode (the exit speed and angle, the teapot effect and the
source's size error are hidden), but wrong by a bias that changes slowly. So the
servo does not integrate the perceived offset (an integrator on a delayed plant
rings); it compares each perceived crossing with the landing the model predicted
from the lip one step earlier, when that liquid left it, and filters the
difference. The estimate does not depend on the correction already applied, so
there is no loop to destabilise: aiming with it is a feed-forward.

The bias is not the same at every flow: a sheet that clings to the outer wall at
a trickle separates as the flow grows (the teapot effect), so the landing moves
outward by centimetres between the probe and the working flow.
:class:`FlowSlopeEstimator` fits that dependence per stream, and the servo aims
for the flow it is about to pour rather than the one it last saw.
"""

from __future__ import annotations

import numpy as np

GRAVITY = 9.81  # m/s^2: the pourers' own model (they do not read the simulator's)


def ballistic_lead(exit_speed: float, drop: float) -> float:
    """Horizontal travel of a stream leaving horizontally at ``exit_speed`` while falling ``drop`` metres."""
    return float(exit_speed * np.sqrt(2 * max(drop, 0.0) / GRAVITY))


class LandingBiasEstimator:
    """A filtered (x, y) bias between perceived and predicted landings, robust to single bad readings.

    The first ``init_readings`` accepted readings start it (their weighted median);
    after that each reading moves it by ``gain × weight`` of the innovation if the
    innovation is within ``gate`` metres, and is rejected otherwise. A run of
    ``max_rejections`` consecutive rejections means the stream itself changed (a
    sheet that clung at the probe flow separates at the working flow): the
    estimate restarts from those readings.
    """

    def __init__(self, init_readings: int = 2, gain: float = 0.35, gate: float = 0.025,
                 max_rejections: int = 2) -> None:
        if init_readings < 1 or max_rejections < 1 or not 0.0 < gain <= 1.0 or gate <= 0.0:
            raise ValueError(f"bad LandingBiasEstimator settings: init_readings={init_readings!r}, gain={gain!r}, "
                             f"gate={gate!r}, max_rejections={max_rejections!r}")
        self.init_readings, self.gain, self.gate, self.max_rejections = init_readings, gain, gate, max_rejections
        self.reset()

    def reset(self) -> None:
        self.bias = np.zeros(2)
        self.initialized = False
        self._pending: list[tuple[np.ndarray, float]] = []
        self._rejected: list[tuple[np.ndarray, float]] = []
        self.accepted = 0

    @staticmethod
    def _weighted_median(items: list[tuple[np.ndarray, float]]) -> np.ndarray:
        values = np.stack([v for v, _ in items])
        weights = np.array([w for _, w in items])
        out = np.empty(2)
        for axis in range(2):
            order = np.argsort(values[:, axis])
            cum = np.cumsum(weights[order])
            out[axis] = values[order[np.searchsorted(cum, cum[-1] / 2)], axis]
        return out

    def start(self, reading: np.ndarray) -> None:
        """Start the estimate from this one reading (m) now, without waiting for ``init_readings`` of them."""
        reading = np.asarray(reading, dtype=float)
        if reading.shape != (2,) or not np.all(np.isfinite(reading)):
            raise ValueError(f"a bias reading is a finite (x, y) in metres, got {reading!r}")
        self.bias, self.initialized = reading.copy(), True
        self._pending, self._rejected = [], []
        self.accepted += 1

    def update(self, reading: np.ndarray, weight: float = 1.0) -> bool:
        """Fold in one bias reading (m) with a weight in (0, 1]; returns whether it was accepted."""
        reading = np.asarray(reading, dtype=float)
        if reading.shape != (2,) or not np.all(np.isfinite(reading)) or not 0.0 < weight <= 1.0:
            return False
        if not self.initialized:
            self._pending.append((reading, weight))
            if len(self._pending) >= self.init_readings:
                self.bias = self._weighted_median(self._pending)
                self.initialized, self._pending = True, []
            self.accepted += 1
            return True
        innovation = reading - self.bias
        if np.linalg.norm(innovation) > self.gate:
            self._rejected.append((reading, weight))
            if len(self._rejected) >= self.max_rejections:
                median = self._weighted_median(self._rejected)
                if all(np.linalg.norm(v - median) <= self.gate for v, _ in self._rejected):
                    self.bias, self._rejected = median, []  # consistent: the stream changed
                else:
                    self._rejected.pop(0)  # scattered: bad readings, not a new stream
            return False
        self._rejected = []
        self.bias = self.bias + self.gain * weight * innovation
        self.accepted += 1
        return True


class FlowSlopeEstimator:
    """How the landing moves with the flow, along the pour: a ridge-regressed slope (m per fraction/s).

    A sheet that clings to the outer wall at a trickle separates as the flow grows (the teapot effect), and a
    faster exit carries farther: either way more flow lands farther out along the pour, by centimetres between the
    probe and the working flow when the mouth is only 5 cm wide. The slope is fitted to the readings of one
    stream — each a bias along the pour and the flow it left at — shrunk toward zero by ``ridge`` until the flows
    spread, and clipped to ``[-max_slope, 0]`` (more flow never lands nearer the lip). Readings farther than
    ``outlier`` metres from the current fit are not used.
    """

    def __init__(self, ridge: float = 5e-4, max_slope: float = 0.6, outlier: float = 0.05, window: int = 30) -> None:
        if ridge <= 0.0 or max_slope < 0.0 or outlier <= 0.0 or window < 2:
            raise ValueError(f"bad FlowSlopeEstimator settings: ridge={ridge!r}, max_slope={max_slope!r}, "
                             f"outlier={outlier!r}, window={window!r}")
        self.ridge, self.max_slope, self.outlier, self.window = ridge, max_slope, outlier, window
        self.reset()

    def reset(self) -> None:
        self.slope = 0.0
        self._items: list[tuple[float, float, float]] = []  # (flow, bias along the pour, weight)
        self._center = (0.0, 0.0)  # the fit's weighted mean (flow, bias): read once three readings are in

    def _fit(self) -> None:
        x, y, w = (np.array(v) for v in zip(*self._items))
        xm, ym = float(np.average(x, weights=w)), float(np.average(y, weights=w))
        sxy = float(np.sum(w * (x - xm) * (y - ym)))
        sxx = float(np.sum(w * (x - xm) ** 2))
        self.slope = float(np.clip(sxy / (sxx + self.ridge), -self.max_slope, 0.0))
        self._center = (xm, ym)

    def update(self, flow: float, along: float, weight: float = 1.0) -> None:
        """One reading: ``along`` (m) is the perceived minus predicted landing along the pour, ``flow`` the flow
        it left at (fraction/s)."""
        if not (np.isfinite(flow) and np.isfinite(along)) or not 0.0 < weight <= 1.0:
            return
        if len(self._items) >= 3:
            xm, ym = self._center
            if abs(along - (ym + self.slope * (flow - xm))) > self.outlier:
                return
        self._items.append((float(flow), float(along), float(weight)))
        self._items = self._items[-self.window:]
        if len(self._items) >= 2:
            self._fit()
