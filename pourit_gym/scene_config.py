"""Scene parameters as plain data.

Everything that changes how a pour looks or behaves — liquids, container
shapes, backgrounds, camera, lighting, distractors — is a frozen dataclass, and a
:class:`SceneConfig` is just lists of them. The built-in ``"seen"`` and
``"unseen"`` sets mirror the paper's generalisation split (seen: water, coffee,
tea; unseen: milk, grape juice, melon juice). A user adds a liquid or a
background with a JSON scene file (see :func:`load_scene_file`), never by editing
the package.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from perception.io.json_files import read_json_file

from .backdrop import check_texture_file

ASSETS = Path(__file__).parent / "assets"
TEXTURES = ASSETS / "textures"

Vec3 = tuple[float, float, float]
MATERIALS = ("opaque", "glass")  # what a container is made of (ContainerSpec.material)
MAX_DISTRACTORS = 8  # distractor bodies each env builds (pourit_gym.episode): a scene may ask for up to this many
MAX_EYE_JITTER = 0.2  # m: the camera's eye moves at most this far (per coordinate) per episode
MAX_DIRECTION_JITTER = 1.0  # added per component to the (unnormalised) light direction, at most


def _nonfinite(value: Any) -> bool:
    """Whether ``value`` (a number or nested lists/tuples of them) holds a NaN or an infinity."""
    if isinstance(value, (tuple, list, np.ndarray)):
        return any(_nonfinite(v) for v in value)
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)) and not math.isfinite(value)


def _check_finite_fields(owner: str, spec: Any) -> None:
    """No field of ``spec`` holds a NaN or an infinity. NaN fails every comparison, so it slips through range checks
    written as ``if not lo <= x <= hi`` only by luck, and JSON reads NaN and Infinity: a NaN light direction renders
    black frames, a NaN radius or jitter fails only at reset, deep inside numpy."""
    for f in dataclasses.fields(spec):
        value = getattr(spec, f.name)
        if _nonfinite(value):
            raise ValueError(f"{owner}: {f.name} must be finite, got {value!r}")


def _check_unit_range(owner: str, name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= 1.0):
        raise ValueError(f"{owner}: {name} must be in [0, 1], got {value!r}")


def _check_name(kind: str, name: Any) -> None:
    """Names key the env's bodies and the dataset's records: a number or an empty name is a mistake, not a name."""
    if not (isinstance(name, str) and name.strip()):
        raise ValueError(f"{kind}: name must be a non-empty string, got {name!r}")


def _check_color(owner: str, name: str, color: tuple) -> None:
    if not isinstance(color, (tuple, list)) or len(color) != 3:
        raise ValueError(f"{owner}: {name} must have 3 components (RGB in [0,1]), got {color!r}")
    for c in color:
        _check_unit_range(owner, name, c)


@dataclass(frozen=True)
class LiquidSpec:
    """How a liquid looks. ``opacity`` 0 is clear water, 1 is milk-like.

    ``refraction`` is the background displacement in pixels at the stream's edge
    (the lens effect that makes clear liquids visible at all); ``flow_coefficient``
    scales the weir discharge (thicker liquids pour slower).
    """

    name: str
    color: Vec3
    opacity: float
    refraction: float = 2.0
    flow_coefficient: float = 0.6

    def __post_init__(self) -> None:
        _check_name("liquid", self.name)
        _check_finite_fields(f"liquid {self.name!r}", self)
        _check_color(f"liquid {self.name!r}", "color", self.color)
        _check_unit_range(f"liquid {self.name!r}", "opacity", self.opacity)
        if not 0.0 <= self.refraction <= 10.0:
            raise ValueError(f"liquid {self.name!r}: refraction must be in [0, 10] px, got {self.refraction!r}")
        if not 0.05 <= self.flow_coefficient <= 1.0:
            raise ValueError(
                f"liquid {self.name!r}: flow_coefficient must be in [0.05, 1], got {self.flow_coefficient!r}"
            )


@dataclass(frozen=True)
class ContainerSpec:
    """An axisymmetric container: outer radius profile from bottom to mouth.

    ``profile`` is a list of (height, outer radius) pairs in metres with heights
    increasing from 0 (the bottom) to the mouth. Every shape the package knows —
    cup, glass, bottle with a neck, bowl — is a profile, so pour rate, capacity,
    mesh and rim collisions all come from the same numbers.

    ``material`` is ``"opaque"`` (painted in ``color``) or ``"glass"``: the camera then sees the background and the
    liquid inside through the walls, displaced and tinted by ``color``, with dark silhouette edges and a specular
    highlight (:mod:`pourit_gym.glass`).
    """

    name: str
    profile: tuple[tuple[float, float], ...]
    wall: float = 0.004
    color: Vec3 = (0.85, 0.85, 0.9)
    material: str = "opaque"

    def __post_init__(self) -> None:
        _check_name("container", self.name)
        who = f"container {self.name!r}"
        _check_finite_fields(who, self)
        prof = np.asarray(self.profile, dtype=float)
        if prof.ndim != 2 or prof.shape[1] != 2 or len(prof) < 2:
            raise ValueError(f"{who}: profile must be >= 2 (height, radius) pairs, got {self.profile!r}")
        if abs(prof[0, 0]) > 1e-9 or np.any(np.diff(prof[:, 0]) <= 0):
            raise ValueError(f"{who}: profile heights must start at 0 and increase, got {prof[:, 0].tolist()}")
        if np.any(prof[:, 1] <= self.wall) or prof[-1, 0] > 0.5 or np.any(prof[:, 1] > 0.2):
            raise ValueError(f"{who}: radii must exceed the wall ({self.wall}) and stay < 0.2 m, heights < 0.5 m")
        if not 0.001 <= self.wall <= 0.02:
            raise ValueError(f"{who}: wall must be in [0.001, 0.02] m, got {self.wall!r}")
        _check_color(who, "color", self.color)
        if self.material not in MATERIALS:
            raise ValueError(f"{who}: material must be one of {list(MATERIALS)}, got {self.material!r}")

    @property
    def is_glass(self) -> bool:
        return self.material == "glass"

    @property
    def height(self) -> float:
        return float(self.profile[-1][0])

    @property
    def mouth_radius(self) -> float:
        """Inner radius at the mouth: what liquid must pass through."""
        return float(self.profile[-1][1]) - self.wall

    @property
    def max_radius(self) -> float:
        return max(r for _, r in self.profile)

    def outer_radius(self, z: np.ndarray) -> np.ndarray:
        prof = np.asarray(self.profile)
        return np.interp(z, prof[:, 0], prof[:, 1])


@dataclass(frozen=True)
class BackgroundSpec:
    """Table and wall: a colour, or an image file used as a texture (path relative to the scene file)."""

    name: str
    table_color: Vec3 = (0.6, 0.5, 0.4)
    wall_color: Vec3 = (0.8, 0.8, 0.8)
    table_texture: str | None = None
    wall_texture: str | None = None

    def __post_init__(self) -> None:
        _check_name("background", self.name)
        _check_finite_fields(f"background {self.name!r}", self)
        _check_color(f"background {self.name!r}", "table_color", self.table_color)
        _check_color(f"background {self.name!r}", "wall_color", self.wall_color)
        for attr in ("table_texture", "wall_texture"):
            path = getattr(self, attr)
            if path is not None:  # read the header only: it exists, is a PNG or JPEG, at most 4096 x 4096
                check_texture_file(path, f"background {self.name!r}: {attr}")


@dataclass(frozen=True)
class CameraSpec:
    """Pinhole camera opposite the robot (the paper's tripod-mounted Azure Kinect).

    ``eye_jitter`` (m, at most :data:`MAX_EYE_JITTER` = 0.2) perturbs each coordinate of the eye per episode so
    models don't learn one view; the jittered eye can neither reach the target nor look straight down at it.
    """

    eye: Vec3 = (1.05, 0.06, 0.3)
    target: Vec3 = (0.57, 0.06, 0.13)
    fov_deg: float = 45.0
    width: int = 256
    height: int = 256
    near: float = 0.05
    far: float = 4.0
    eye_jitter: float = 0.02

    def __post_init__(self) -> None:
        _check_finite_fields("camera", self)
        for name in ("width", "height"):
            if not isinstance(getattr(self, name), numbers.Integral):
                raise ValueError(f"camera: {name} must be an integer, got {getattr(self, name)!r}")
        if not (16 <= self.width <= 2048 and 16 <= self.height <= 2048):
            raise ValueError(f"camera: width/height must be in [16, 2048], got {self.width}x{self.height}")
        if not 5.0 <= self.fov_deg <= 120.0:
            raise ValueError(f"camera: fov_deg must be in [5, 120], got {self.fov_deg!r}")
        if not 0 < self.near < self.far:
            raise ValueError(f"camera: need 0 < near < far, got near={self.near!r} far={self.far!r}")
        if not 0.0 <= self.eye_jitter <= MAX_EYE_JITTER:
            raise ValueError(f"camera: eye_jitter must be in [0, {MAX_EYE_JITTER}] m, got {self.eye_jitter!r}")
        if np.linalg.norm(np.subtract(self.target, self.eye)) < 1e-3:
            raise ValueError("camera: eye and target coincide")
        # the eye moves within a cube of half-side eye_jitter: it must stay off the vertical through the target
        horizontal = float(np.hypot(*np.subtract(self.target, self.eye)[:2]))
        if horizontal <= math.sqrt(2) * self.eye_jitter + 1e-3:
            raise ValueError(f"camera: the eye is {horizontal:.3f} m from the vertical through the target: with "
                             f"eye_jitter={self.eye_jitter!r} it could look straight up or down")


@dataclass(frozen=True)
class LightingSpec:
    """Ranges sampled per episode: light direction jitter, ambient/diffuse strength, image gain.

    ``direction_jitter`` (at most :data:`MAX_DIRECTION_JITTER`) is added to each component of ``direction``; it
    must be small enough that the jittered direction can never vanish.
    """

    direction: Vec3 = (0.6, 0.3, 1.0)
    direction_jitter: float = 0.5
    ambient: tuple[float, float] = (0.45, 0.7)
    diffuse: tuple[float, float] = (0.35, 0.6)
    gain: tuple[float, float] = (0.85, 1.15)

    def __post_init__(self) -> None:
        _check_finite_fields("lighting", self)
        if not 0.0 <= self.direction_jitter <= MAX_DIRECTION_JITTER:
            raise ValueError(f"lighting: direction_jitter must be in [0, {MAX_DIRECTION_JITTER}], "
                             f"got {self.direction_jitter!r}")
        norm = float(np.linalg.norm(self.direction))
        if norm <= math.sqrt(3) * self.direction_jitter + 1e-3:
            raise ValueError(f"lighting: direction {list(self.direction)!r} (length {norm:.3g}) could vanish with "
                             f"direction_jitter={self.direction_jitter!r}: lengthen it or lower the jitter")
        for name in ("ambient", "diffuse", "gain"):
            _check_range("lighting", name, getattr(self, name), 0.0, 2.0)


def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _check_pair(owner: str, name: str, value: Any, integer: bool = False) -> None:
    """A [low, high] pair of numbers (or integers), said as such: not "'int' object is not iterable"."""
    what = "integers" if integer else "numbers"
    if not isinstance(value, (tuple, list)):
        raise ValueError(f"{owner}: {name} must be a [low, high] pair of {what}, got {value!r}")
    if len(value) != 2:
        raise ValueError(f"{owner}: {name} needs a [low, high] pair of {what}, got {len(value)} value(s): "
                         f"{list(value)!r}")
    kind = numbers.Integral if integer else numbers.Real
    if not all(isinstance(v, kind) and not isinstance(v, bool) for v in value):
        raise ValueError(f"{owner}: {name} must be a [low, high] pair of {what}, got {list(value)!r}")


def _check_range(owner: str, name: str, value: Any, low: float, high: float, integer: bool = False) -> None:
    _check_pair(owner, name, value, integer)
    lo, hi = value
    if not (np.isfinite(lo) and np.isfinite(hi) and low <= lo <= hi <= high):
        raise ValueError(f"{owner}: {name} must satisfy {low} <= low <= high <= {high}, got {list(value)!r}")


@dataclass(frozen=True)
class StreamPhysicsSpec:
    """Ranges of the hidden stream physics drawn per episode (:mod:`pourit_gym.stream_physics`; README justifies
    each). A [v, v] range fixes a value; :meth:`off` is the idealised stream the pourers' model assumes."""

    exit_coefficient: tuple[float, float] = (0.5, 1.0)  # exit speed / sqrt(2 g head)
    exit_angle_deg: tuple[float, float] = (0.0, 30.0)  # below horizontal
    separation_speed: tuple[float, float] = (0.1, 0.32)  # m/s: slower sheets cling (teapot effect)
    cling_drop: tuple[float, float] = (0.01, 0.05)  # m run down the outer wall before release
    flow_scale: tuple[float, float] = (0.8, 1.25)  # discharge coefficient relative to the liquid's nominal one
    glug_amplitude: tuple[float, float] = (0.3, 0.6)  # relative flow pulsing of a necked source
    glug_hz: tuple[float, float] = (3.0, 6.0)
    neck_ratio: float = 0.7  # a source whose mouth is narrower than this fraction of its body glugs
    wrist_noise_ml: tuple[float, float] = (0.5, 1.5)  # std of one wrist reading
    wrist_lag_s: tuple[float, float] = (0.02, 0.08)

    def __post_init__(self) -> None:
        who = "stream_physics"
        _check_finite_fields(who, self)
        _check_range(who, "exit_coefficient", self.exit_coefficient, 0.1, 1.0)
        _check_range(who, "exit_angle_deg", self.exit_angle_deg, 0.0, 80.0)
        _check_range(who, "separation_speed", self.separation_speed, 0.0, 2.0)
        _check_range(who, "cling_drop", self.cling_drop, 0.0, 0.15)
        _check_range(who, "flow_scale", self.flow_scale, 0.2, 3.0)
        _check_range(who, "glug_amplitude", self.glug_amplitude, 0.0, 0.95)
        _check_range(who, "glug_hz", self.glug_hz, 0.0, 30.0)
        _check_range(who, "wrist_noise_ml", self.wrist_noise_ml, 0.0, 50.0)
        _check_range(who, "wrist_lag_s", self.wrist_lag_s, 0.0, 0.5)
        if not (isinstance(self.neck_ratio, (int, float)) and 0.0 <= self.neck_ratio <= 1.0):
            raise ValueError(f"{who}: neck_ratio must be a number in [0, 1], got {self.neck_ratio!r}")

    @classmethod
    def off(cls) -> StreamPhysicsSpec:
        """The idealised stream: horizontal exit at 0.9 sqrt(2 g head), no clinging, no pulses, a perfect wrist."""
        return cls((0.9, 0.9), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (1.0, 1.0), (0.0, 0.0), (0.0, 0.0), 0.0,
                   (0.0, 0.0), (0.0, 0.0))


@dataclass(frozen=True)
class TargetMotionSpec:
    """How the target moves (a hand holding the cup): the peak speeds and the extent of its path, in m/s and m."""

    linear_speed: tuple[float, float] = (0.02, 0.04)  # peak speed of the back-and-forth
    linear_extent: tuple[float, float] = (0.04, 0.07)  # its amplitude
    random_max_speed: float = 0.04  # the smooth random path never moves faster
    random_extent: float = 0.07  # nor farther from its start

    def __post_init__(self) -> None:
        _check_finite_fields("target_motion", self)
        _check_range("target_motion", "linear_speed", self.linear_speed, 0.0, 0.5)
        _check_range("target_motion", "linear_extent", self.linear_extent, 0.0, 0.3)
        for name in ("random_max_speed", "random_extent"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 < v <= 0.5):
                raise ValueError(f"target_motion: {name} must be a number in (0, 0.5], got {v!r}")


@dataclass(frozen=True)
class SceneConfig:
    """What an episode may be drawn from. Each reset samples one of each list."""

    name: str
    liquids: tuple[LiquidSpec, ...]
    sources: tuple[ContainerSpec, ...]
    targets: tuple[ContainerSpec, ...]
    backgrounds: tuple[BackgroundSpec, ...]
    camera: CameraSpec = field(default_factory=CameraSpec)
    lighting: LightingSpec = field(default_factory=LightingSpec)
    distractors: tuple[int, int] = (0, 3)
    liquid_ml: tuple[float, float] = (120.0, 180.0)
    stream_physics: StreamPhysicsSpec = field(default_factory=StreamPhysicsSpec)
    target_motion: TargetMotionSpec = field(default_factory=TargetMotionSpec)

    def __post_init__(self) -> None:
        for attr in ("liquids", "sources", "targets", "backgrounds"):
            items = getattr(self, attr)
            if len(items) == 0:
                raise ValueError(f"scene {self.name!r}: {attr} must not be empty")
            names = [x.name for x in items]
            if len(set(names)) != len(names):
                raise ValueError(f"scene {self.name!r}: duplicate names in {attr}: {names}")
        _check_finite_fields(f"scene {self.name!r}", self)
        _check_range(f"scene {self.name!r}", "distractors", self.distractors, 0, MAX_DISTRACTORS, integer=True)
        _check_range(f"scene {self.name!r}", "liquid_ml", self.liquid_ml, 10.0, 1000.0)

    def with_camera(self, **changes: Any) -> SceneConfig:
        return dataclasses.replace(self, camera=dataclasses.replace(self.camera, **changes))


def _tex(name: str) -> str:
    return str(TEXTURES / name)


SEEN_LIQUIDS = (
    LiquidSpec("water", (0.86, 0.93, 1.0), 0.06, refraction=3.0, flow_coefficient=0.62),
    LiquidSpec("coffee", (0.28, 0.16, 0.08), 0.9, refraction=1.0, flow_coefficient=0.6),
    LiquidSpec("tea", (0.72, 0.42, 0.12), 0.45, refraction=2.0, flow_coefficient=0.62),
)
UNSEEN_LIQUIDS = (
    LiquidSpec("milk", (0.96, 0.95, 0.9), 0.95, refraction=0.5, flow_coefficient=0.58),
    LiquidSpec("grape_juice", (0.42, 0.08, 0.3), 0.75, refraction=1.5, flow_coefficient=0.58),
    LiquidSpec("melon_juice", (0.55, 0.85, 0.35), 0.4, refraction=2.0, flow_coefficient=0.6),
)

# Source containers: held by the gripper (outer diameter < 8 cm, the Panda's max opening).
SEEN_SOURCES = (
    ContainerSpec("mug", ((0.0, 0.034), (0.1, 0.036)), color=(0.9, 0.9, 0.92)),
    ContainerSpec("tall_glass", ((0.0, 0.028), (0.13, 0.035)), color=(0.8, 0.9, 0.92), material="glass"),
    ContainerSpec("bottle", ((0.0, 0.035), (0.09, 0.035), (0.115, 0.02), (0.14, 0.017)), color=(0.3, 0.55, 0.4)),
)
UNSEEN_SOURCES = (
    ContainerSpec("jar", ((0.0, 0.038), (0.09, 0.038)), color=(0.85, 0.75, 0.55)),
    ContainerSpec("flask", ((0.0, 0.037), (0.07, 0.03), (0.12, 0.022)), color=(0.6, 0.6, 0.75)),
    ContainerSpec("carafe", ((0.0, 0.03), (0.06, 0.037), (0.12, 0.03)), color=(0.95, 0.8, 0.6), material="glass"),
)
# Target containers: on the table or held by a person; mouths from narrow (vase) to wide (bowl).
SEEN_TARGETS = (
    ContainerSpec("cup", ((0.0, 0.04), (0.09, 0.046)), color=(0.95, 0.95, 0.95)),
    ContainerSpec("bowl", ((0.0, 0.035), (0.03, 0.055), (0.065, 0.068)), color=(0.8, 0.3, 0.25)),
    ContainerSpec("vase", ((0.0, 0.045), (0.08, 0.048), (0.12, 0.036)), color=(0.55, 0.7, 0.95), material="glass"),
)
UNSEEN_TARGETS = (
    ContainerSpec("beaker", ((0.0, 0.042), (0.11, 0.042)), color=(0.85, 0.95, 0.9), material="glass"),
    ContainerSpec("pot", ((0.0, 0.055), (0.08, 0.058)), color=(0.35, 0.35, 0.38)),
    ContainerSpec("teapot_body", ((0.0, 0.05), (0.06, 0.06), (0.1, 0.038)), color=(0.9, 0.8, 0.5)),
)
SEEN_BACKGROUNDS = (
    BackgroundSpec("wood_plain", (0.55, 0.4, 0.28), (0.85, 0.85, 0.8), _tex("wood.png"), None),
    BackgroundSpec("grey_tiles", (0.5, 0.5, 0.52), (0.9, 0.9, 0.9), None, _tex("tiles.png")),
    BackgroundSpec("white_poster", (0.85, 0.85, 0.82), (0.7, 0.75, 0.8), _tex("cloth.png"), _tex("poster.png")),
)
UNSEEN_BACKGROUNDS = (
    BackgroundSpec("marble_brick", (0.8, 0.8, 0.8), (0.6, 0.35, 0.3), _tex("marble.png"), _tex("brick.png")),
    BackgroundSpec("dark_check", (0.2, 0.22, 0.25), (0.5, 0.5, 0.5), _tex("checker.png"), None),
    BackgroundSpec("green_stripes", (0.3, 0.45, 0.3), (0.9, 0.85, 0.7), None, _tex("stripes.png")),
)

SEEN = SceneConfig("seen", SEEN_LIQUIDS, SEEN_SOURCES, SEEN_TARGETS, SEEN_BACKGROUNDS)
UNSEEN = SceneConfig("unseen", UNSEEN_LIQUIDS, UNSEEN_SOURCES, UNSEEN_TARGETS, UNSEEN_BACKGROUNDS)
PRESETS: dict[str, SceneConfig] = {"seen": SEEN, "unseen": UNSEEN}
# Scenes shipped as scene files, by name. "validation" shares no liquid, container or texture with the
# test splits (and has its own camera pose and jitter): every choice — the pourers' settings, perception's
# weights and thresholds — is tuned there, never on "seen"/"unseen" (docs/evaluation.md). Use seeds of its own
# (the README's are 1000–1029), since the hidden stream physics is drawn from the episode seed alone.
# "narrow" holds the seen liquids, sources and backgrounds with targets whose mouths are 4.7-5.4 cm wide inside (a
# test scene); "narrow_validation" is the validation scene with other narrow targets, for tuning on them.
SCENE_FILES: dict[str, Path] = {name: ASSETS / "scenes" / f"{name}.json"
                                for name in ("validation", "novel_probe", "narrow", "narrow_validation")}
SCENE_NAMES = tuple(PRESETS) + tuple(SCENE_FILES)

_LIST_FIELDS = {
    "liquids": LiquidSpec,
    "sources": ContainerSpec,
    "targets": ContainerSpec,
    "backgrounds": BackgroundSpec,
}


def _is_pair(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and len(v) == 2 and all(_is_number(x) for x in v)


# What a JSON value must look like for a field of each annotation (the dataclasses' own checks then judge its range),
# so that a wrong type is named by its field instead of surfacing as a TypeError inside a comparison.
_JSON_TYPES: dict[str, tuple[str, Any]] = {
    "str": ("a string", lambda v: isinstance(v, str)),
    "str | None": ("a string or null", lambda v: v is None or isinstance(v, str)),
    "float": ("a number", _is_number),
    "int": ("an integer", lambda v: isinstance(v, numbers.Integral) and not isinstance(v, bool)),
    "Vec3": ("a list of 3 numbers", lambda v: isinstance(v, (list, tuple)) and len(v) == 3
             and all(_is_number(x) for x in v)),
    "tuple[float, float]": ("a [low, high] pair of numbers", _is_pair),
    "tuple[tuple[float, float], ...]": ("a list of [height, radius] pairs of numbers",
                                        lambda v: isinstance(v, (list, tuple)) and all(_is_pair(x) for x in v)),
}


def _check_json_type(where: str, key: str, value: Any, annotation: Any) -> None:
    expected = _JSON_TYPES.get(str(annotation))
    if expected is not None and not expected[1](value):
        raise ValueError(f"{where}: {key} must be {expected[0]}, got {value!r}")


def _kwargs(cls: type, raw: dict, where: str, base_dir: Path) -> dict[str, Any]:
    """Validate keys and value types against the dataclass and turn JSON lists into tuples."""
    if not isinstance(raw, dict):
        raise ValueError(f"{where}: expected an object, got {raw!r}")
    known = {f.name: f.type for f in dataclasses.fields(cls)}
    unknown = set(raw) - set(known)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(known)}")
    kwargs = {}
    for key, value in raw.items():
        _check_json_type(where, key, value, known[key])
        if _nonfinite(value):  # JSON reads NaN and Infinity
            raise ValueError(f"{where}: {key} must be finite, got {value!r}")
        if key.endswith("_texture") and value is not None:
            value = str((base_dir / value).resolve()) if not Path(value).is_absolute() else value
        elif isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        kwargs[key] = value
    return kwargs


def _build(cls: type, raw: dict, where: str, base_dir: Path, base: Any = None) -> Any:
    kwargs = _kwargs(cls, raw, where, base_dir)
    try:
        return dataclasses.replace(base, **kwargs) if base is not None else cls(**kwargs)
    except TypeError as exc:
        raise ValueError(f"{where}: {exc}") from None


def updated_spec(base: Any, raw: Any, where: str) -> Any:
    """``base`` (a spec dataclass) with the fields ``raw`` gives; unknown fields and bad values name ``where``."""
    return _build(type(base), raw, where, Path("."), base)


def stream_physics_spec(value: Any, base: StreamPhysicsSpec, where: str) -> StreamPhysicsSpec:
    """A stream-physics section: ``"off"`` (the idealised stream), a spec, or the fields to change in ``base``."""
    if value == "off":
        return StreamPhysicsSpec.off()
    if isinstance(value, StreamPhysicsSpec):
        return value
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be 'off', a StreamPhysicsSpec or an object of its fields, got {value!r}")
    return updated_spec(base, value, where)


def scene_from_dict(raw: dict, base_dir: Path | str = ".") -> SceneConfig:
    """Build a scene from plain data (the JSON file's content).

    ``"extends"`` names a preset or a shipped scene file (default ``"seen"``); each list given replaces
    the base's list, and ``"add_liquids"``/``"add_sources"``/... append to it.
    """
    base_dir = Path(base_dir)
    if not isinstance(raw, dict):
        raise ValueError(f"a scene must be a JSON object, got {type(raw).__name__}")
    raw = dict(raw)
    base_name = raw.pop("extends", "seen")
    if not isinstance(base_name, str) or base_name not in SCENE_NAMES:
        raise ValueError(f"scene 'extends' must be one of {sorted(SCENE_NAMES)}, got {base_name!r}")
    base = PRESETS[base_name] if base_name in PRESETS else load_scene_file(SCENE_FILES[base_name])
    changes: dict[str, Any] = {"name": raw.pop("name", f"{base_name}+file")}
    _check_json_type("scene", "name", changes["name"], "str")
    for key, cls in _LIST_FIELDS.items():
        for mode in (key, f"add_{key}"):
            if mode not in raw:
                continue
            items = raw.pop(mode)
            if not isinstance(items, list):
                raise ValueError(f"scene {mode!r} must be a list, got {items!r}")
            built = tuple(_build(cls, it, f"scene {mode}[{i}]", base_dir) for i, it in enumerate(items))
            current = changes.get(key, getattr(base, key)) if mode.startswith("add_") else ()
            changes[key] = tuple(current) + built
    if "camera" in raw:
        changes["camera"] = _build(CameraSpec, raw.pop("camera"), "scene camera", base_dir, base.camera)
    if "lighting" in raw:
        changes["lighting"] = _build(LightingSpec, raw.pop("lighting"), "scene lighting", base_dir, base.lighting)
    if "stream_physics" in raw:
        changes["stream_physics"] = stream_physics_spec(raw.pop("stream_physics"), base.stream_physics,
                                                        "scene stream_physics")
    if "target_motion" in raw:
        changes["target_motion"] = updated_spec(base.target_motion, raw.pop("target_motion"), "scene target_motion")
    for key, integer in (("distractors", True), ("liquid_ml", False)):
        if key in raw:
            value = raw.pop(key)
            _check_pair("scene", key, value, integer)  # the type; SceneConfig checks the range
            if _nonfinite(value):
                raise ValueError(f"scene: {key} must be finite, got {value!r}")
            changes[key] = tuple(value)
    if raw:
        raise ValueError(f"scene: unknown key(s) {sorted(raw)}")
    return dataclasses.replace(base, **changes)


def load_scene_file(path: str | Path) -> SceneConfig:
    """Read a JSON scene file; relative texture paths are relative to the file. Every error names the file."""
    raw = read_json_file(path, "scene file")
    try:
        return scene_from_dict(raw, Path(path).parent)
    except ValueError as exc:
        raise ValueError(f"scene file {str(path)!r}: {exc}") from None


def resolve_scene(scene: str | Path | SceneConfig | dict) -> SceneConfig:
    """Accept a preset name, a JSON path, a dict or a SceneConfig."""
    if isinstance(scene, SceneConfig):
        return scene
    if isinstance(scene, dict):
        return scene_from_dict(scene)
    if isinstance(scene, (str, Path)):
        if str(scene) in PRESETS:
            return PRESETS[str(scene)]
        if str(scene) in SCENE_FILES:
            return load_scene_file(SCENE_FILES[str(scene)])
        if str(scene).endswith(".json") or Path(scene).exists():
            return load_scene_file(scene)
        raise ValueError(f"unknown scene {str(scene)!r}: use one of {sorted(SCENE_NAMES)} "
                         "or a path to a .json scene file")
    raise ValueError(f"scene must be a preset name, a .json path, a dict or a SceneConfig, got {scene!r}")
