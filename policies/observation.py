"""The observation, parsed into named fields (Meta-World style: a policy reads these, never raw keys)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from perception.geometry.lifting import mouth_center
from pourit_gym.rotations import quaternion_to_matrix


@dataclass
class ParsedObservation:
    """The observation fields the scripted pourers use, named."""

    ee: np.ndarray  # commanded gripper position (m)
    tilt: float  # commanded tilt (rad)
    fill: float  # the wrist's reading of the fraction still in the source (delayed, noisy)
    request: float  # fraction of the liquid to pour
    source_center: np.ndarray
    source_axes: np.ndarray  # NOCS axes as columns: y = symmetry axis, x = spout
    source_size: np.ndarray  # estimated (height, diameter)
    target_center: np.ndarray
    target_axes: np.ndarray
    target_size: np.ndarray
    target_velocity: np.ndarray
    distance: np.ndarray  # perceived (dx, dy) of the stream's crossing from the estimated target mouth
    distance_valid: bool
    distance_confidence: float  # how far perception trusts that reading, in [0, 1]
    distance_age: float = 0.0  # s since the camera frame behind the reading (0: a new frame this step)
    target_mouth_diameter: float = float("nan")  # estimated inner mouth diameter (m); NaN: read the box's diameter

    @classmethod
    def parse(cls, obs: dict[str, np.ndarray]) -> ParsedObservation:
        sp, tp = np.asarray(obs["source_pose"], float), np.asarray(obs["target_pose"], float)
        ld = np.asarray(obs["liquid_distance"], float)
        confidence = float(np.asarray(obs.get("distance_confidence", [1.0 if ld[2] > 0.5 else 0.0]))[0])
        age = float(np.asarray(obs.get("distance_age", [0.0]))[0])  # without it: a new reading every step
        mouth = float(np.asarray(obs.get("target_mouth_diameter", [np.nan]))[0])  # without it: the box's diameter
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
            distance_confidence=confidence,
            distance_age=age,
            target_mouth_diameter=mouth,
        )

    @property
    def target_mouth(self) -> np.ndarray:
        return mouth_center(self.target_center, self.target_axes, self.target_size[0])

    @property
    def target_mouth_radius(self) -> float:
        """The estimated inner radius at the mouth: what the stream must pass through (an observation without
        ``target_mouth_diameter`` gives the box's half-width, which overstates a necked or flared mouth)."""
        d = self.target_mouth_diameter
        return float(d if np.isfinite(d) and d > 0 else self.target_size[1]) / 2

    def source_lip(self, mouth_fraction: float) -> np.ndarray:
        return estimated_lip(self.source_center, self.source_axes, self.source_size, mouth_fraction)


def estimated_lip(center: np.ndarray, axes: np.ndarray, size: np.ndarray, mouth_fraction: float) -> np.ndarray:
    """Estimated lowest mouth point of a source box: its top along y, toward the spout along x."""
    return mouth_center(center, axes, size[0]) + axes[:, 0] * (mouth_fraction * size[1] / 2)
