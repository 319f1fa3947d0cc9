"""A model of a SAR-Net-style category-level pose estimator — not an estimator.

The paper's robot gets container poses and sizes from SAR-Net (Lin et al.,
CVPR 2022) at 20 Hz. What matters for the benchmark is how that estimator
*errs*, so this stub returns the ground truth corrupted the way such
estimators are: per-update Gaussian jitter on translation and rotation, a
per-episode translation bias (calibration and segmentation offsets), a
per-episode *size* error (transparent necks make size estimates inaccurate,
the failure mode the paper blames for pose-only pouring), and a finite update
rate, so estimates go stale between updates. It never looks at an image.

Poses are reported in the NOCS/SAR-Net object convention: ``y`` is the
symmetry axis (up through the neck), ``x`` the spout direction, ``z = x × y``
the tilt axis; the origin is the centre of the object's bounding box.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# body frame (z = axis, x = spout) -> NOCS frame (y = axis, x = spout)
BODY_TO_NOCS = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class PoseNoise:
    """Error model parameters (defaults: a good but imperfect estimator)."""

    translation_std: float = 0.003  # m, per update
    rotation_std_deg: float = 1.5  # per update
    bias_std: float = 0.006  # m, per episode
    size_error_std: float = 0.15  # relative, per episode
    update_hz: float = 20.0

    def __post_init__(self) -> None:
        for name in ("translation_std", "rotation_std_deg", "bias_std", "size_error_std"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"PoseNoise.{name} must be finite and >= 0, got {v!r}")
        if not (np.isfinite(self.update_hz) and self.update_hz > 0):
            raise ValueError(f"PoseNoise.update_hz must be > 0, got {self.update_hz!r}")


@dataclass
class PoseEstimate:
    position: np.ndarray  # (3,) bounding-box centre, world frame
    rotation: np.ndarray  # (3,3) NOCS axes as columns, world frame
    size: np.ndarray  # (2,) height, max diameter (m)
    velocity: np.ndarray  # (3,) finite-difference velocity of the estimates
    stamp: float  # simulated time of the update this came from


def _random_rotation(rng: np.random.Generator, std_rad: float) -> np.ndarray:
    w = rng.normal(0.0, std_rad, 3)
    angle = np.linalg.norm(w)
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx


@dataclass
class _Track:
    scale: float
    bias: np.ndarray
    last: PoseEstimate | None = None


@dataclass
class PoseEstimatorStub:
    """Noisy, rate-limited poses and sizes of named objects. Randomness comes from the env's generator."""

    noise: PoseNoise = field(default_factory=PoseNoise)
    _tracks: dict[str, _Track] = field(default_factory=dict)
    _rng: np.random.Generator | None = None

    def reset(self, rng: np.random.Generator, names: tuple[str, ...]) -> None:
        self._rng = rng
        n = self.noise
        self._tracks = {
            name: _Track(
                scale=float(np.clip(1.0 + rng.normal(0.0, n.size_error_std), 0.6, 1.4)),
                bias=rng.normal(0.0, n.bias_std, 3),
            )
            for name in names
        }

    def size_scale(self, name: str) -> float:
        return self._tracks[name].scale

    def observe(
        self, name: str, time: float, position: np.ndarray, body_rotation: np.ndarray, size: np.ndarray
    ) -> PoseEstimate:
        """The estimate available at ``time`` for an object whose true centre/rotation/size are given."""
        if self._rng is None or name not in self._tracks:
            raise ValueError(f"pose stub: unknown object {name!r}; call reset() with it first")
        track = self._tracks[name]
        last = track.last
        if last is not None and time < last.stamp + 1.0 / self.noise.update_hz - 1e-9:
            return last
        rng, n = self._rng, self.noise
        pos = position + track.bias + rng.normal(0.0, n.translation_std, 3)
        rot = _random_rotation(rng, np.radians(n.rotation_std_deg)) @ body_rotation @ BODY_TO_NOCS
        if last is None:
            vel = np.zeros(3)
        else:
            raw = (pos - last.position) / max(time - last.stamp, 1e-6)
            vel = 0.7 * last.velocity + 0.3 * raw
        track.last = PoseEstimate(pos, rot, np.asarray(size) * track.scale, vel, time)
        return track.last
