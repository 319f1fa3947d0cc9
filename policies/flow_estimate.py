"""The poured amount and the flow rate from the wrist's delayed, noisy fill readings.

A finite difference of two readings is all noise (a few ml over a 0.1 s step is
a flow of tens of ml/s), so the estimate is a least-squares line through the
last ``window`` readings: its value now is the fill, minus its slope the rate.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class WristFlowEstimator:
    """Also the flow-onset detector: the readings form a baseline (the source at rest), and the flow is confirmed
    once the last two readings' mean falls below it by ``sigmas`` times their noise (or ``min_drop``, whichever is
    larger) — found, not assumed, so a quiet sensor confirms a flow sooner.

    The baseline starts with the last ``prior`` readings before :meth:`watch` (the source carried upright, at
    rest) and goes on with every reading older than the last two. Without the readings from before, a flow that
    began as the watch did (the pre-tilt reached the onset) would form its own baseline: the drop it is compared
    against would be its own, and the wrist would not confirm it for seconds."""

    def __init__(self, window: int, dt: float, min_drop: float = 0.006, sigmas: float = 3.0, prior: int = 4) -> None:
        if window < 2:
            raise ValueError(f"the flow estimate needs a window of >= 2 readings, got {window!r}")
        if prior < 0:
            raise ValueError(f"the onset baseline's prior readings must be >= 0, got {prior!r}")
        self.window, self.dt, self.min_drop, self.sigmas = window, dt, min_drop, sigmas
        self.readings: deque[float] = deque(maxlen=window)
        self.fill, self.rate = 1.0, 0.0
        self.baseline: list[float] = []
        self.recent: deque[float] = deque(maxlen=2)
        self.history: deque[float] = deque(maxlen=prior)  # the last readings, for the next watch

    def flow_confirmed(self) -> bool:
        """Whether the readings since :meth:`watch` show liquid leaving (call once per update while watching)."""
        if len(self.baseline) < 4 or len(self.recent) < 2:
            return False
        base = np.asarray(self.baseline)
        # one reading's noise from successive differences: a flow already under way in the baseline (a slope)
        # does not count as noise
        sigma = float(np.std(np.diff(base))) / np.sqrt(2)
        noise = sigma / np.sqrt(2) + sigma / np.sqrt(len(base))
        return float(np.mean(base) - np.mean(self.recent)) > max(self.min_drop, self.sigmas * noise)

    def watch(self) -> None:
        """Start a baseline: the last ``prior`` readings so far, and from now on every reading older than the
        last two, count as 'at rest'."""
        self.baseline = list(self.history)
        self.recent = deque(maxlen=2)

    def update(self, reading: float) -> None:
        if len(self.recent) == 2:
            self.baseline.append(self.recent[0])
        self.recent.append(float(reading))
        self.history.append(float(reading))
        self.readings.append(float(reading))
        y = np.asarray(self.readings)
        if len(y) < 2:
            self.fill, self.rate = float(y[-1]), 0.0
            return
        t = np.arange(len(y)) * self.dt
        slope, intercept = np.polyfit(t, y, 1)
        self.fill = float(intercept + slope * t[-1])
        self.rate = float(max(-slope, 0.0))

    @property
    def poured(self) -> float:
        return 1.0 - self.fill
