"""A model of a SAR-Net-style category-level pose estimator — not an estimator.

The paper's robot gets container poses and sizes from SAR-Net (Lin et al.,
CVPR 2022) at 20 Hz. What matters for the benchmark is how that estimator
*errs*, so this stub returns the ground truth corrupted the way such
estimators are: per-update Gaussian jitter on translation and rotation, a
per-episode translation bias (calibration and segmentation offsets), a
per-episode *size* error (transparent necks make size estimates inaccurate,
the failure mode the paper blames for pose-only pouring; the mouth's diameter,
read off the recovered shape, errs by the same ratio) with the box anchored
at the container's base, so the estimated lip is off by ``(1 - s)·H``, and a
finite update rate, so estimates go stale between updates. It never looks at
an image. The defaults (:data:`SOURCE_ERROR`, :data:`TARGET_ERROR`) err where
an estimator of a transparent source would, and keep small the errors that no
liquid feedback can see (the target's pose, the source's depth).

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
class ObjectError:
    """One object's per-episode errors.

    ``size_*``: the estimated-to-true size ratio ``s`` is drawn per episode from
    N(size_mean, size_std) clipped to ``size_range``. With ``base_anchored`` the
    estimator fits its box to the visible body from the base up (what a depth
    camera sees of a transparent container is its base and its outline, not where
    the glass ends), so the box's top — the estimated lip — sits ``(1 - s)·H``
    from the true one along the axis; otherwise the box keeps the true centre and
    the error is split between both ends. ``bias_std``: a per-episode offset (m)
    per world axis (x is the camera's depth direction here, y the pouring
    direction, z up).
    """

    bias_std: tuple[float, float, float] = (0.003, 0.003, 0.003)
    size_mean: float = 1.0
    size_std: float = 0.0
    size_range: tuple[float, float] = (0.6, 1.4)
    base_anchored: bool = True

    def __post_init__(self) -> None:
        bias = np.asarray(self.bias_std, dtype=float)
        if bias.shape != (3,) or not np.all(np.isfinite(bias)) or np.any(bias < 0):
            raise ValueError(f"ObjectError.bias_std must be three finite numbers >= 0, got {self.bias_std!r}")
        lo, hi = self.size_range
        if not (0.1 <= lo <= hi <= 3.0):
            raise ValueError(f"ObjectError.size_range must satisfy 0.1 <= low <= high <= 3, got {self.size_range!r}")
        if not (np.isfinite(self.size_mean) and lo <= self.size_mean <= hi):
            raise ValueError(f"ObjectError.size_mean must lie in size_range {self.size_range}, got {self.size_mean!r}")
        if not (np.isfinite(self.size_std) and self.size_std >= 0):
            raise ValueError(f"ObjectError.size_std must be finite and >= 0, got {self.size_std!r}")


EXACT = ObjectError(bias_std=(0.0, 0.0, 0.0))
# A transparent source: the size is underestimated (the neck and the glass above the liquid are hard to see) and
# widely spread, and the pose is about 1 cm off in the image plane; its depth (x) stays within a few mm.
SOURCE_ERROR = ObjectError(bias_std=(0.003, 0.01, 0.01), size_mean=0.85, size_std=0.12, size_range=(0.6, 1.2))
# The target stands on the table and is seen whole: few mm, a few per cent. No liquid feedback could correct an
# error here (the distance is measured from the estimated mouth), so it stays small — or no servo could win.
TARGET_ERROR = ObjectError(bias_std=(0.003, 0.003, 0.002), size_std=0.02, size_range=(0.9, 1.1))


@dataclass(frozen=True)
class PoseNoise:
    """Error model parameters (defaults: an estimator of a transparent source and an opaque, resting target).

    Per update: Gaussian jitter of the position (``translation_std``) and the rotation; per episode: each
    object's :class:`ObjectError` (``source``, ``target``; any other name gets ``other``).
    """

    translation_std: float = 0.003  # m, per update
    rotation_std_deg: float = 1.5  # per update
    update_hz: float = 20.0
    source: ObjectError = SOURCE_ERROR
    target: ObjectError = TARGET_ERROR
    other: ObjectError = ObjectError()

    def __post_init__(self) -> None:
        for name in ("translation_std", "rotation_std_deg"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"PoseNoise.{name} must be finite and >= 0, got {v!r}")
        if not (isinstance(self.update_hz, (int, float)) and np.isfinite(self.update_hz) and self.update_hz > 0):
            raise ValueError(f"PoseNoise.update_hz must be > 0, got {self.update_hz!r}")
        for name in ("source", "target", "other"):
            if not isinstance(getattr(self, name), ObjectError):
                raise ValueError(f"PoseNoise.{name} must be an ObjectError, got {getattr(self, name)!r}")

    @classmethod
    def exact(cls) -> PoseNoise:
        """The ground truth (in the NOCS convention, at the update rate): for tests and upper bounds."""
        return cls(0.0, 0.0, 20.0, EXACT, EXACT, EXACT)

    def error_of(self, name: str) -> ObjectError:
        return {"source": self.source, "target": self.target}.get(name, self.other)


@dataclass
class PoseEstimate:
    position: np.ndarray  # (3,) bounding-box centre, world frame
    rotation: np.ndarray  # (3,3) NOCS axes as columns, world frame
    size: np.ndarray  # (2,) height, max diameter (m): the NOCS box
    velocity: np.ndarray  # (3,) finite-difference velocity of the estimates
    stamp: float  # simulated time of the update this came from
    # inner diameter at the mouth (m), NaN where not given: SAR-Net recovers the object's shape (the "R" of its name),
    # and a container's mouth is read off that shape, not off the box (a necked jar's box is twice its mouth)
    mouth_diameter: float = float("nan")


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
    base_anchored: bool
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
        self._tracks = {}
        for name in names:
            err = n.error_of(name)
            scale = float(np.clip(rng.normal(err.size_mean, err.size_std), *err.size_range))
            self._tracks[name] = _Track(scale, rng.normal(0.0, 1.0, 3) * np.asarray(err.bias_std), err.base_anchored)

    def size_scale(self, name: str) -> float:
        return self._tracks[name].scale

    def observe(
        self, name: str, time: float, position: np.ndarray, body_rotation: np.ndarray, size: np.ndarray,
        mouth_diameter: float = float("nan"),
    ) -> PoseEstimate:
        """The estimate available at ``time`` for an object whose true centre/rotation/size (and inner mouth
        diameter) are given. The mouth is off by the same per-episode ratio as the size: both come from one fitted
        shape, so an estimator that sees a container too small sees its mouth too small as well."""
        if self._rng is None or name not in self._tracks:
            raise ValueError(f"pose stub: unknown object {name!r}; call reset() with it first")
        track = self._tracks[name]
        last = track.last
        if last is not None and time < last.stamp + 1.0 / self.noise.update_hz - 1e-9:
            return last
        rng, n = self._rng, self.noise
        pos = position + track.bias + rng.normal(0.0, n.translation_std, 3)
        if track.base_anchored:  # the box grows from the base: its centre moves by half the height error
            pos = pos - body_rotation[:, 2] * (1.0 - track.scale) * float(size[0]) / 2
        rot = _random_rotation(rng, np.radians(n.rotation_std_deg)) @ body_rotation @ BODY_TO_NOCS
        if last is None:
            vel = np.zeros(3)
        else:
            raw = (pos - last.position) / max(time - last.stamp, 1e-6)
            vel = 0.7 * last.velocity + 0.3 * raw
        track.last = PoseEstimate(pos, rot, np.asarray(size) * track.scale, vel, time,
                                  float(mouth_diameter) * track.scale)
        return track.last
