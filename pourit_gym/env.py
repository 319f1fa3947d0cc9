"""The PourIt! pouring environment."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from perception.geometry import liquid_to_target_distance
from perception.registry import PERCEPTIONS, make_perception

from . import task
from .backdrop import NEUTRAL, apply_textures, plane_texture
from .bullet import Bullet
from .camera import Camera
from .containers import build_pour_table, capacity, revolution_mesh
from .liquid import Liquid, Tap, TargetGeometry
from .liquid_distance import PlanarOffset, mask_from_prediction, mouth_center, perceived_distance
from .liquid_render import composite_liquid, draw_stream
from .pose_stub import PoseEstimate, PoseEstimatorStub, PoseNoise
from .robot import Panda, matrix_to_quaternion
from .scene_config import BackgroundSpec, ContainerSpec, LiquidSpec, SceneConfig, resolve_scene
from .target_motion import MOTION_MODES, TargetMotion

TABLE_HEIGHT = 0.0
WALL_X = -0.48  # the wall's front face, behind the robot
MAX_EE_SPEED = 0.15  # m/s at |action| = 1
MAX_TILT_RATE = 1.2  # rad/s at |action| = 1
TILT_LIMITS = (-0.3, 2.4)  # rad
WORKSPACE_LOW = np.array([0.3, -0.35, TABLE_HEIGHT + 0.1])
WORKSPACE_HIGH = np.array([0.8, 0.45, 0.6])
N_DISTRACTORS = 4
FAUCET_HEIGHT = 0.3
PARKED = np.array([0.0, 0.0, -5.0])
PERCEPTION_NAMES = ("oracle", "none") + tuple(PERCEPTIONS)  # the rest are built by perception.registry


@dataclass
class Perceived:
    """What the perception saw at the last step: the mask it used and the segmenter's raw output (None
    for the oracle) — for visualisation (``pourit demo``) and debugging, never read by the env itself."""

    mask: np.ndarray
    prediction: Any


@dataclass
class Frame:
    """One camera frame with everything the simulator knows about it."""

    rgb: np.ndarray  # (H, W, 3) uint8, liquid composited
    depth: np.ndarray  # (H, W) float32 metric depth of the scene (liquid not included)
    segmentation: np.ndarray  # (H, W) int32 PyBullet body id, -1 background
    liquid_mask: np.ndarray  # (H, W) bool: visible liquid outside both containers
    time: float


@dataclass
class EpisodeScene:
    liquid: LiquidSpec
    source: ContainerSpec
    target: ContainerSpec
    background: BackgroundSpec
    volume_ml: float


def _box(low: float, high: float, n: int) -> spaces.Box:
    return spaces.Box(low, high, (n,), dtype=np.float32)


class PourEnv(gym.Env):
    """Pour liquid from a held container into a static or moving target, from camera feedback.

    ## Description
    A Franka Panda on a table holds a source container and must pour a requested
    amount of particle liquid into a target container that is static, moves
    linearly back and forth, or follows a smooth random path (the paper's Static,
    Dym.(L), Dym.(R); speeds ≤ 4 cm/s, see :mod:`pourit_gym.target_motion`). A
    camera opposite the robot renders RGB frames. Liquid leaves the source at a
    rate set by its geometry, tilt and fill level and flies ballistically
    (:mod:`pourit_gym.liquid`). The observation carries the *perceived*
    liquid-to-target offset from the env's ``perception``.

    ## Action Space
    ``Box(-1, 1, (4,), float32)``: end-effector velocity (x, y, z) in the world
    frame, scaled by 0.15 m/s, and the tilt rate about the approach axis, scaled
    by 1.2 rad/s (positive tilts the spout, on the source's −y side, down). The
    commanded pose is clipped to the workspace and the tilt to [−0.3, 2.4] rad.
    Actions outside [−1, 1] are clipped; NaN or wrong-shaped actions raise.

    ## Observation Space
    ``Dict`` of float32 boxes:

    * ``ee_position`` (3,) commanded gripper position (m), ``tilt`` (1,) (rad),
      ``joint_positions`` (7,) arm joints (rad);
    * ``source_fill`` (1,) fraction of the initial liquid still in the source
      (what a wrist force sensor reads), ``pour_request`` (1,) fraction to pour;
    * ``source_pose``/``target_pose`` (7,) position + quaternion (x, y, z, w) in
      the NOCS convention (y = symmetry axis, x = spout), ``source_size``/
      ``target_size`` (2,) height and diameter (m), ``target_velocity`` (3,) —
      all from the SAR-Net-style pose stub (:mod:`pourit_gym.pose_stub`);
    * ``liquid_distance`` (3,) ``(dx, dy, valid)``: perceived horizontal offset
      (m) of where the stream crosses the estimated target-mouth height from the
      estimated mouth centre (:mod:`pourit_gym.liquid_distance`); zeros with
      ``valid = 0`` when there is no stream or no perception.

    ## Rewards
    ``10 · (Δin_target − 2 · Δspilled)`` per step, in fractions of the initial
    liquid (:func:`pourit_gym.task.pour_reward`).

    ## Success
    ``info["is_success"]``: at least 90 % of the requested amount is in the
    target and at most 3 % of the liquid has been spilled
    (:func:`pourit_gym.task.is_success`).

    ## Episode End
    Terminates when nothing is in flight and either the source is empty, or at
    least 2 % has been poured and the source is back below 0.5 rad tilt (one
    pour per episode: setting the source upright ends it). Truncated by the
    registered time limit (200 steps = 20 s at 10 Hz).

    ## Info
    ``poured``, ``in_source``, ``in_flight``, ``in_target``, ``spilled``
    (fractions; the last four sum to 1 at every step), ``is_success``,
    ``true_distance`` the same offset from the true particles and the true
    mouth, a :class:`~pourit_gym.liquid_distance.PlanarOffset` (array-like (2,),
    NaN without a stream, NaN-equal so identical episodes have equal infos), ``perceived_valid``, ``flow_rate_ml_s``,
    ``time``, and the names of the episode's liquid, containers and background.

    ## Arguments
    * ``motion``: ``"static"``, ``"linear"`` or ``"random"``.
    * ``scene``: ``"seen"``, ``"unseen"``, a path to a JSON scene file, a dict or
      a :class:`~pourit_gym.scene_config.SceneConfig`.
    * ``perception``: ``"oracle"`` (ground-truth mask), ``"none"``, ``"pourit"`` /
      ``"cam"`` (the shipped PourIt! / plain-CAM checkpoints), or an object with
      ``predict(rgb)`` returning a mask (or something with ``.mask``). An object that
      also has ``predict_with_poses(rgb, K, T_world_cam, source, target)`` gets the
      camera and the estimated container poses with every frame, and that is called instead.
    * ``render_mode``: ``None`` or ``"rgb_array"``.
    * ``pose_noise``: a :class:`~pourit_gym.pose_stub.PoseNoise`.
    * ``n_units``: number of liquid particles (units of volume); ``control_hz``,
      ``physics_hz``.

    ## Version History
    * v0: initial release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        motion: str = "static",
        scene: Any = "seen",
        perception: Any = "oracle",
        render_mode: str | None = None,
        pose_noise: PoseNoise | None = None,
        n_units: int = 600,
        control_hz: float = 10.0,
        physics_hz: float = 120.0,
    ) -> None:
        if motion not in MOTION_MODES:
            raise ValueError(f"unknown motion mode {motion!r}; expected one of {MOTION_MODES}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; expected None or 'rgb_array'")
        if isinstance(perception, str):
            if perception not in PERCEPTION_NAMES:
                raise ValueError(
                    f"unknown perception {perception!r}; expected one of {PERCEPTION_NAMES} "
                    "or an object with a predict(rgb) method"
                )
            if perception in PERCEPTIONS:
                perception = make_perception(perception)  # torch only when a learned model is asked for
        elif not callable(getattr(perception, "predict", None)):
            raise ValueError(f"perception object {perception!r} has no predict(rgb) method")
        if not (isinstance(n_units, int) and 50 <= n_units <= 20000):
            raise ValueError(f"n_units must be an int in [50, 20000], got {n_units!r}")
        if not (1.0 <= control_hz <= 60.0) or not (control_hz < physics_hz <= 2000.0):
            raise ValueError(
                f"need 1 <= control_hz <= 60 and control_hz < physics_hz <= 2000, got {control_hz}, {physics_hz}"
            )
        self.motion = motion
        self.scene: SceneConfig = resolve_scene(scene)
        self.perception = perception
        self.render_mode = render_mode
        self.n_units = n_units
        self.control_dt = 1.0 / control_hz
        self.substeps = int(round(physics_hz / control_hz))
        self.physics_dt = self.control_dt / self.substeps
        self.pose_stub = PoseEstimatorStub(pose_noise or PoseNoise())

        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "ee_position": _box(-2, 2, 3),
                "tilt": _box(-np.pi, np.pi, 1),
                "joint_positions": _box(-4, 4, 7),
                "source_fill": _box(0, 1, 1),
                "pour_request": _box(0, 1, 1),
                "source_pose": _box(-2, 2, 7),
                "source_size": _box(0, 1, 2),
                "target_pose": _box(-2, 2, 7),
                "target_size": _box(0, 1, 2),
                "target_velocity": _box(-1, 1, 3),
                "liquid_distance": _box(-1, 1, 3),
            }
        )
        self._build_world()
        self._frame: Frame | None = None
        self._static_layer: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._liquid: Liquid | None = None

    # --- world, built once ---------------------------------------------------------------
    def _build_world(self) -> None:
        self.sim = Bullet(self.physics_dt)
        sim = self.sim
        self.table = sim.create_box(np.array([0.9, 0.9, 0.02]), np.array([0.35, 0.0, TABLE_HEIGHT - 0.02]), np.ones(4))
        self.wall = sim.create_box(np.array([0.02, 1.6, 0.9]), np.array([WALL_X - 0.02, 0.0, 0.6]), np.ones(4))
        self.robot = Panda(sim, np.array([0.0, 0.0, TABLE_HEIGHT]))
        self._source_bodies = {}
        self._target_bodies = {}
        for spec in self.scene.sources:
            v, f = revolution_mesh(spec, z_offset=-spec.height / 2)
            self._source_bodies[spec.name] = sim.create_mesh(v, f, np.array([*spec.color, 1.0]))
        for spec in self.scene.targets:
            v, f = revolution_mesh(spec, z_offset=0.0)
            self._target_bodies[spec.name] = sim.create_mesh(v, f, np.array([*spec.color, 1.0]))
        self._pour_tables = {s.name: build_pour_table(s) for s in self.scene.sources}
        self._capacities = {s.name: capacity(s) for s in self.scene.sources + self.scene.targets}
        self._faucet = sim.create_cylinder(0.012, FAUCET_HEIGHT, PARKED, np.array([0.55, 0.57, 0.6, 1.0]))
        self._distractors = []
        for i in range(N_DISTRACTORS):
            if i % 2:
                body = sim.create_cylinder(0.03, 0.1, PARKED, np.array([0.5, 0.5, 0.5, 1]))
            else:
                body = sim.create_box(np.array([0.04, 0.03, 0.05]), PARKED, np.array([0.5, 0.5, 0.5, 1]))
            self._distractors.append(body)

    # --- episode -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode. ``options`` (for data collection):

        * ``"liquid_ml"``: override the sampled volume; ``0`` gives an *empty* source
          (every random draw is the same as with liquid, so replaying the same
          actions replays the same trajectory and images, minus the liquid);
        * ``"tap"``: ``True``/``False`` — a tap scene: the robot sets the source aside
          and a faucet over the target runs (``True``) or not (``False``).
        """
        super().reset(seed=seed)
        if callable(getattr(self.perception, "reset", None)):
            self.perception.reset()  # stateful perception (e.g. optical flow's previous frame)
        options = dict(options or {})
        unknown = set(options) - {"liquid_ml", "tap"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; expected 'liquid_ml' and/or 'tap'")
        rng = self.np_random
        sc = self.scene
        pick = lambda items: items[int(rng.integers(len(items)))]  # noqa: E731
        source, target = pick(sc.sources), pick(sc.targets)
        volume_ml = float(rng.uniform(*sc.liquid_ml))
        volume_ml = min(volume_ml, 0.8 * self._capacities[source.name] * 1e6)
        if "liquid_ml" in options:
            volume_ml = float(options["liquid_ml"])
            if not (np.isfinite(volume_ml) and 0.0 <= volume_ml <= self._capacities[source.name] * 1e6):
                raise ValueError(
                    f"reset option liquid_ml={options['liquid_ml']!r} must be in [0, capacity of "
                    f"{source.name!r} = {self._capacities[source.name] * 1e6:.0f} ml]"
                )
        tap_on = options.get("tap")
        if tap_on is not None and not isinstance(tap_on, (bool, np.bool_)):
            raise ValueError(f"reset option tap must be True or False, got {tap_on!r}")
        self.episode = EpisodeScene(pick(sc.liquids), source, target, pick(sc.backgrounds), volume_ml)
        self._apply_appearance(rng)

        origin = np.array([rng.uniform(0.55, 0.62), rng.uniform(-0.04, 0.04), TABLE_HEIGHT])
        self.target_motion = TargetMotion.sample(self.motion, origin, rng)
        self.pour_request = float(rng.uniform(0.5, 0.8))
        for name, body in self._source_bodies.items():
            if name != source.name:
                self.sim.set_pose(body, PARKED, np.array([0, 0, 0, 1.0]))
        for name, body in self._target_bodies.items():
            if name != target.name:
                self.sim.set_pose(body, PARKED, np.array([0, 0, 0, 1.0]))
        self._source_body = self._source_bodies[source.name]
        self._target_body = self._target_bodies[target.name]

        self.time = 0.0
        start = origin + np.array(
            [rng.uniform(-0.03, 0.03), rng.uniform(0.16, 0.22), target.height + rng.uniform(0.14, 0.2)]
        )
        tap = None
        self.sim.set_pose(self._faucet, PARKED, np.array([0, 0, 0, 1.0]))
        if tap_on is not None:
            outlet = origin + np.array(
                [rng.uniform(-0.01, 0.01), rng.uniform(-0.015, 0.015), target.height + rng.uniform(0.12, 0.2)]
            )
            tap = Tap(outlet, bool(tap_on))
            self.sim.set_pose(self._faucet, outlet + np.array([0.0, 0.0, FAUCET_HEIGHT / 2]), np.array([0, 0, 0, 1.0]))
            start = np.array([0.45, 0.4, 0.45])  # the arm waits aside, its container out of the way
        self.ee_cmd = np.clip(start, WORKSPACE_LOW, WORKSPACE_HIGH)
        self.tilt_cmd = 0.0
        grip = source.outer_radius(np.array([source.height / 2]))[0]
        self.robot.reset(self.ee_cmd, self.tilt_cmd, grip)
        self._place_bodies()
        self._liquid = Liquid(
            self.n_units,
            volume_ml * 1e-6,
            source,
            self._pour_tables[source.name],
            self.episode.liquid,
            TargetGeometry.from_spec(target, self._capacities[target.name]),
            TABLE_HEIGHT,
            rng,
            tap=tap,
        )
        self.pose_stub.reset(rng, ("source", "target"))
        self._frame = None
        self._static_layer = None
        self._estimates = self._estimate()
        self._distance = (np.full(2, np.nan), False)
        self._counts_prev = self._liquid.counts()
        if self.perception != "none":
            self._perceive()
        return self._observation(), self._info()

    def _apply_appearance(self, rng: np.random.Generator) -> None:
        ep, sc = self.episode, self.scene
        bg = ep.background
        cam = sc.camera
        eye = np.asarray(cam.eye) + rng.uniform(-cam.eye_jitter, cam.eye_jitter, 3)
        self.camera = Camera(eye, np.asarray(cam.target, float), cam.fov_deg, cam.width, cam.height, cam.near, cam.far)
        self._textures = []
        x_axis, y_axis, z_axis = np.eye(3)
        for body, color, texture, origin, u_axis, v_axis in (
            (self.table, bg.table_color, bg.table_texture, np.array([0.0, 0.0, TABLE_HEIGHT]), x_axis, y_axis),
            (self.wall, bg.wall_color, bg.wall_texture, np.array([WALL_X, 0.0, 0.0]), y_axis, -z_axis),
        ):
            if texture is None:
                self.sim.set_color(body, np.array([*color, 1.0]))
            else:
                self.sim.set_color(body, np.array([NEUTRAL, NEUTRAL, NEUTRAL, 1.0]))
                self._textures.append(plane_texture(self.camera, body, texture, origin, u_axis, v_axis))
        li = sc.lighting
        direction = np.asarray(li.direction) + rng.uniform(-li.direction_jitter, li.direction_jitter, 3)
        self._light = dict(
            light_direction=direction,
            light_color=np.ones(3),
            ambient=float(rng.uniform(*li.ambient)),
            diffuse=float(rng.uniform(*li.diffuse)),
            specular=0.1,
        )
        self._gain = float(rng.uniform(*li.gain))
        n = int(rng.integers(sc.distractors[0], min(sc.distractors[1], N_DISTRACTORS) + 1))
        for i, body in enumerate(self._distractors):
            if i < n:
                side = 1.0 if rng.random() < 0.5 else -1.0
                pos = np.array([rng.uniform(0.3, 0.9), side * rng.uniform(0.22, 0.45), TABLE_HEIGHT + 0.05])
                self.sim.set_pose(body, pos, np.array([0, 0, np.sin(rng.uniform(0, np.pi)), 1.0]) / 1.0)
                self.sim.set_color(body, np.array([*rng.uniform(0.1, 0.95, 3), 1.0]))
            else:
                self.sim.set_pose(body, PARKED, np.array([0, 0, 0, 1.0]))

    def _place_bodies(self) -> None:
        src_pos, src_R = self.robot.held_pose()
        self.sim.set_pose(self._source_body, src_pos, matrix_to_quaternion(src_R))
        self.sim.set_pose(self._target_body, self.target_motion.position(self.time), np.array([0, 0, 0, 1.0]))

    def step(self, action):
        if self._liquid is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (4,):
            raise ValueError(f"action must have shape (4,), got {action.shape}: {action!r}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action!r}")
        action = np.clip(action, -1.0, 1.0)
        self.ee_cmd = np.clip(self.ee_cmd + action[:3] * MAX_EE_SPEED * self.control_dt, WORKSPACE_LOW, WORKSPACE_HIGH)
        self.tilt_cmd = float(np.clip(self.tilt_cmd + action[3] * MAX_TILT_RATE * self.control_dt, *TILT_LIMITS))
        self.robot.command(self.ee_cmd, self.tilt_cmd)
        for _ in range(self.substeps):
            self.sim.step()
            self.time += self.physics_dt
            src_pos, src_R = self.robot.held_pose()
            self._liquid.step(self.physics_dt, src_pos, src_R, self.target_motion.position(self.time))
        self._place_bodies()  # the containers are visual-only: place them once, for the camera
        self._frame = None
        self._estimates = self._estimate()
        if self.perception != "none":
            self._perceive()
        counts = self._liquid.counts()
        n = self.n_units
        reward = task.pour_reward(
            (counts.in_target - self._counts_prev.in_target) / n, (counts.spilled - self._counts_prev.spilled) / n
        )
        self._counts_prev = counts
        f = counts.fractions(n)
        terminated = task.pour_finished(f["in_source"], f["in_flight"], f["poured"], self.tilt_cmd)
        return self._observation(), float(reward), bool(terminated), False, self._info()

    # --- sensing -------------------------------------------------------------------------
    def _estimate(self) -> dict[str, PoseEstimate]:
        ep = self.episode
        src_pos, src_R = self.robot.held_pose()
        tgt_pos = self.target_motion.position(self.time)
        tgt_center = tgt_pos + np.array([0.0, 0.0, ep.target.height / 2])
        return {
            "source": self.pose_stub.observe(
                "source", self.time, src_pos, src_R, np.array([ep.source.height, 2 * ep.source.max_radius])
            ),
            "target": self.pose_stub.observe(
                "target", self.time, tgt_center, np.eye(3), np.array([ep.target.height, 2 * ep.target.max_radius])
            ),
        }

    def _static_bodies(self) -> list[int]:
        return [self.table, self.wall, self._faucet, *self._distractors]

    def _render_bodies(self, hide: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render with ``hide`` moved out of view, then put them back exactly where they were."""
        poses = [self.sim.get_pose(b) for b in hide]
        for b in hide:
            self.sim.set_pose(b, PARKED, np.array([0, 0, 0, 1.0]))
        cam = self.camera
        rgb, depth_buf, seg = self.sim.render(
            cam.width, cam.height, cam.view_matrix, cam.projection_matrix, **self._light
        )
        for b, (pos, quat) in zip(hide, poses):
            self.sim.set_pose(b, pos, quat)
        return rgb, cam.linear_depth(depth_buf), seg

    def render_frame(self) -> Frame:
        """The camera frame at the current time (cached until the next step).

        The table, wall and distractors never move within an episode, so they are
        rendered (and textured) once per episode; each frame renders only the
        robot and the containers and merges the two layers by depth. The result is
        the same image TinyRenderer would give for the whole scene, at about half
        the cost (measured by ``benchmarks/sim_speed.py``).
        """
        if self._frame is not None:
            return self._frame
        if self._static_layer is None:
            rgb, depth, seg = self._render_bodies([self.robot.body, self._source_body, self._target_body])
            self._static_layer = (apply_textures(rgb, seg, self._textures), depth, seg)
        s_rgb, s_depth, s_seg = self._static_layer
        d_rgb, d_depth, d_seg = self._render_bodies(self._static_bodies())
        front = (d_seg >= 0) & (d_depth < s_depth)
        rgb = np.where(front[..., None], d_rgb, s_rgb)
        depth = np.where(front, d_depth, s_depth)
        seg = np.where(front, d_seg, s_seg)
        if self._gain != 1.0:
            rgb = np.clip(rgb.astype(np.float32) * self._gain, 0, 255).astype(np.uint8)
        liq = self._liquid
        coverage, mask = draw_stream(self.camera, depth, liq.flying_positions(), liq.radius[liq.fly])
        rgb = composite_liquid(rgb, coverage, self.episode.liquid)
        self._frame = Frame(rgb, depth, seg, mask, self.time)
        return self._frame

    def _perceive(self) -> None:
        frame = self.render_frame()
        pred = None
        if isinstance(self.perception, str):  # "oracle"
            mask = frame.liquid_mask
        else:
            with_poses = getattr(self.perception, "predict_with_poses", None)
            if with_poses is not None:  # models that use the estimated poses (e.g. to crop their ROI)
                est = self._estimates
                pred = with_poses(frame.rgb, self.camera.K, self.camera.T_world_cam, est["source"], est["target"])
            else:
                pred = self.perception.predict(frame.rgb)
            mask = mask_from_prediction(pred, frame.liquid_mask.shape)
        offset, valid, _ = perceived_distance(mask, self.camera, self._estimates["source"], self._estimates["target"])
        self._distance = (offset, valid)
        self.last_perception = Perceived(mask, pred)

    last_perception: Perceived | None = None

    def true_distance(self) -> PlanarOffset:
        """Ground-truth offset from the true particles and the true mouth (NaN without a stream)."""
        offset, valid = liquid_to_target_distance(self._liquid.flying_positions(), self.true_target_mouth())
        return PlanarOffset(offset if valid else np.full(2, np.nan))

    def _observation(self) -> dict[str, np.ndarray]:
        est = self._estimates
        offset, valid = self._distance
        dist = np.array([*offset, 1.0]) if valid else np.zeros(3)
        counts = self._liquid.counts()

        def pose(e: PoseEstimate) -> np.ndarray:
            return np.concatenate([e.position, matrix_to_quaternion(e.rotation)])

        obs = {
            "ee_position": self.ee_cmd,
            "tilt": np.array([self.tilt_cmd]),
            "joint_positions": self.robot.joint_positions(),
            "source_fill": np.array([counts.in_source / self.n_units]),
            "pour_request": np.array([self.pour_request]),
            "source_pose": pose(est["source"]),
            "source_size": est["source"].size,
            "target_pose": pose(est["target"]),
            "target_size": est["target"].size,
            "target_velocity": est["target"].velocity,
            "liquid_distance": dist,
        }
        return {
            k: np.clip(v, self.observation_space[k].low, self.observation_space[k].high).astype(np.float32)
            for k, v in obs.items()
        }

    def _info(self) -> dict[str, Any]:
        f = self._liquid.counts().fractions(self.n_units)
        ep = self.episode
        return {
            **f,
            "is_success": task.is_success(f["in_target"], f["spilled"], self.pour_request),
            "true_distance": self.true_distance(),
            "perceived_valid": bool(self._distance[1]),
            "flow_rate_ml_s": self._liquid.flow_rate * 1e6,
            "time": self.time,
            "liquid": ep.liquid.name,
            "source": ep.source.name,
            "target": ep.target.name,
            "background": ep.background.name,
        }

    # --- helpers for policies, data collection and tests --------------------------------------
    @property
    def liquid(self) -> Liquid:
        if self._liquid is None:
            raise RuntimeError("call reset() first")
        return self._liquid

    def true_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Ground-truth (centre, rotation in the NOCS convention) of both containers, world frame."""
        from .pose_stub import BODY_TO_NOCS

        src_pos, src_R = self.robot.held_pose()
        tgt = self.target_motion.position(self.time) + np.array([0.0, 0.0, self.episode.target.height / 2])
        return {"source": (src_pos, src_R @ BODY_TO_NOCS), "target": (tgt, BODY_TO_NOCS.copy())}

    def pose_estimates(self) -> dict[str, PoseEstimate]:
        """The pose stub's current estimates (what the observation carries)."""
        return dict(self._estimates)

    def true_target_mouth(self) -> np.ndarray:
        return self.target_motion.position(self.time) + np.array([0.0, 0.0, self.episode.target.height])

    def estimated_target_mouth(self) -> np.ndarray:
        return mouth_center(self._estimates["target"])

    def render(self):
        if self.render_mode == "rgb_array":
            return self.render_frame().rgb.copy()
        return None

    def close(self) -> None:
        if getattr(self, "sim", None) is not None:
            self.sim.close()
            self.sim = None
