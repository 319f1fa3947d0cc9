"""How far a liquid-distance reading can be trusted, from the lifted stream alone (a number in [0, 1]).

A learned mask is wrong now and then — a blob on the lip, on an edge, on the
gripper — and a wrong reading looks just like a right one to the controller.
What distinguishes them is the shape of what was lifted. The confidence is the
product of four factors, each in [0, 1]:

* **support**: stream points within ``band`` of the mouth height (a measured
  crossing, at least ``measured_floor``); an extrapolated one gets
  ``extrapolated_support`` at most, decaying with the distance extrapolated
  beyond ``free_extrapolation`` (the rim hides the last centimetres of a stream
  entering the mouth) over ``extrapolation_scale``;
* **smoothness**: a falling stream is a smooth curve — the RMS residual of a
  cubic fit of (x, y, z) along the path from its top down (by arc length), over
  ``residual_scale``;
* **origin**: a stream starts at the source's lip — the distance from its top
  to the estimated source mouth, beyond ``origin_slack``, over ``origin_scale``;
* **extent**: a handful of pixels is not a stream — points over ``min_points``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ConfidenceModel:
    band: float = 0.02  # m around the mouth height
    band_points: int = 4  # points in the band for full support
    measured_floor: float = 0.6
    extrapolated_support: float = 0.9
    free_extrapolation: float = 0.02  # m
    extrapolation_scale: float = 0.04  # m
    residual_scale: float = 0.006  # m
    origin_slack: float = 0.06  # m
    origin_scale: float = 0.05  # m
    min_points: int = 10

    def __call__(self, stream_world: np.ndarray, mouth_world: np.ndarray, source_mouth_world: np.ndarray) -> float:
        pts = np.asarray(stream_world, dtype=float).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if len(pts) < 3:
            return 0.0
        z_m = float(mouth_world[2])
        z = pts[:, 2]
        if z.min() - self.band <= z_m <= z.max() + self.band:
            support = min(1.0, float(np.sum(np.abs(z - z_m) <= self.band)) / self.band_points)
            support = max(support, self.measured_floor)  # spans the mouth height, thinly sampled there
        else:
            gap = float(min(abs(z.min() - z_m), abs(z.max() - z_m)))
            extra = max(gap - self.free_extrapolation, 0.0)
            support = self.extrapolated_support * float(np.exp(-extra / self.extrapolation_scale))
        rms = self._roughness(pts)
        smoothness = float(np.exp(-rms / self.residual_scale))
        top = pts[np.argmax(z)]
        start = float(np.linalg.norm(top - np.asarray(source_mouth_world, dtype=float)))
        origin = float(np.clip(1.0 - (start - self.origin_slack) / self.origin_scale, 0.0, 1.0))
        extent = min(1.0, len(pts) / self.min_points)
        return float(np.clip(support * smoothness * origin * extent, 0.0, 1.0))


    @staticmethod
    def _roughness(pts: np.ndarray) -> float:
        """RMS distance (m) of the points from a cubic through them, parametrised by arc length from the top."""
        path = pts[np.argsort(-pts[:, 2], kind="stable")]
        steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(steps)])
        if len(path) < 5 or s[-1] < 1e-3:
            return float(np.sqrt(np.mean(np.sum((pts - pts.mean(0)) ** 2, axis=1))))
        s = s / s[-1]
        coeffs = np.polynomial.polynomial.polyfit(s, path, 3)
        residual = path - np.polynomial.polynomial.polyval(s, coeffs).T
        return float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


reading_confidence = ConfidenceModel()


@dataclass(frozen=True)
class ReadingCalibration:
    """What the lifted stream's shape cannot tell, folded into the reading's confidence (each factor in [0, 1]).

    A mask on a glass edge or on a full glass source can lift to a smooth curve that starts at the lip — the shape
    factors above pass it — yet two other signals tell it from a stream (measured on the validation scene's loop
    frames, ``python -m benchmarks.loop_frames --scenes validation``):

    * **the classifier's score**: on the frames with nothing in flight where a mask still fired, the image-level
      probability that liquid is flowing stays lower than on real streams; the factor rises from 0 at
      ``score_floor`` (the env passes a segmenter's own ``gate`` instead: a segmenter read ungated, gate 0, has no
      score factor) to 1 at probability 1 (a square root, so a sure classifier is barely discounted);
    * **temporal consistency**: a stream moves by millimetres between control steps; a reading with no valid
      reading the step before, or one that jumped more than ``jump`` metres from it, gets ``first_reading``.

    The defaults were chosen on the validation scene's loop frames only (docs/perception.md).
    """

    score_floor: float = 0.5  # classifier probability where the score factor reaches 0 (0: no score factor)
    first_reading: float = 1.0  # factor of a reading without a consistent predecessor (1: no temporal factor)
    jump: float = 0.03  # m between consecutive readings' crossings

    def __post_init__(self) -> None:
        if not 0.0 <= self.score_floor < 1.0:
            raise ValueError(f"ReadingCalibration.score_floor must be in [0, 1), got {self.score_floor!r}")
        if not 0.0 <= self.first_reading <= 1.0:
            raise ValueError(f"ReadingCalibration.first_reading must be in [0, 1], got {self.first_reading!r}")
        if not self.jump > 0.0:
            raise ValueError(f"ReadingCalibration.jump must be > 0 m, got {self.jump!r}")

    def score_factor(self, score: float | None, floor: float | None = None) -> float:
        """The factor for the classifier's probability ``score`` (None: a mask without a score, factor 1);
        ``floor`` replaces ``score_floor`` (the env passes a segmenter's own ``gate``: a frame it gates off has
        no reading, one just above it the factor 0; a segmenter read ungated, gate 0, none)."""
        floor = self.score_floor if floor is None else float(floor)
        if not 0.0 <= floor < 1.0:
            raise ValueError(f"score factor floor must be in [0, 1), got {floor!r}")
        if score is None or floor == 0.0:
            return 1.0
        if not np.isfinite(score):
            return 0.0
        return float(np.sqrt(np.clip((score - floor) / (1.0 - floor), 0.0, 1.0)))

    def temporal_factor(self, offset: np.ndarray, previous: np.ndarray | None) -> float:
        """The factor of a reading at ``offset`` (m) after the previous step's valid reading (None: there was none)."""
        if previous is None or float(np.linalg.norm(np.asarray(offset) - previous)) > self.jump:
            return self.first_reading
        return 1.0


reading_calibration = ReadingCalibration()
