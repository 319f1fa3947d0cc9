"""The PourIt! pouring environment: the wiring of its parts and the control step.

The parts, each with one job and public methods (after panda-gym's
``RobotTaskEnv``): the scene's bodies (:class:`~pourit_gym.scene.PourScene`),
the episode sampler (:class:`~pourit_gym.episode.EpisodeSampler`: every random
draw of ``reset``), the liquid (:class:`~pourit_gym.liquid.Liquid`), the pose
stub, the renderer (:class:`~pourit_gym.renderer.LayeredRenderer`) and the
perception adapter (:mod:`pourit_gym.perception_adapter`). Reward, success and
episode end are the pure functions of :mod:`pourit_gym.task`.
"""

from __future__ import annotations

import dataclasses
import numbers
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from perception.geometry.lifting import liquid_to_target_distance, mouth_center

from . import task
from .bullet import Bullet
from .camera import Camera
from .control import (
    DEFAULT_CONTROL_HZ,
    DEFAULT_PHYSICS_HZ,
    TABLE_HEIGHT,
    check_action,
    integrate_action,
    perception_period,
)
from .episode import Episode, EpisodeSampler, check_reset_options
from .liquid import Liquid, TargetGeometry
from .liquid_distance import PlanarOffset
from .perception_adapter import Perceived, PerceptionContext, make_perception_adapter
from .pose_stub import BODY_TO_NOCS, PoseEstimate, PoseEstimatorStub, PoseNoise
from .renderer import Frame, LayeredRenderer
from .rotations import matrix_to_quaternion
from .scene import PourScene
from .scene_config import (
    SceneConfig,
    StreamPhysicsSpec,
    TargetMotionSpec,
    resolve_scene,
    stream_physics_spec,
    updated_spec,
)
from .stream_physics import WristSensor
from .target_motion import MOTION_MODES


def _with_overrides(scene: SceneConfig, stream_physics: Any, target_motion: Any) -> SceneConfig:
    """The scene with the env's ``stream_physics`` / ``target_motion`` arguments in place of its own sections."""
    changes: dict[str, Any] = {}
    if stream_physics is not None:
        changes["stream_physics"] = stream_physics_spec(stream_physics, scene.stream_physics, "stream_physics")
    if target_motion is not None:
        if not isinstance(target_motion, TargetMotionSpec):
            target_motion = updated_spec(scene.target_motion, target_motion, "target_motion")
        changes["target_motion"] = target_motion
    return dataclasses.replace(scene, **changes) if changes else scene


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
    * ``source_fill`` (1,) fraction of the initial liquid still in the source as
      a wrist force sensor reads it (a few ml of noise, tens of ms of lag:
      :class:`~pourit_gym.stream_physics.WristSensor`), ``pour_request`` (1,)
      fraction to pour;
    * ``source_pose``/``target_pose`` (7,) position + quaternion (x, y, z, w) in
      the NOCS convention (y = symmetry axis, x = spout), ``source_size``/
      ``target_size`` (2,) height and diameter (m) of the NOCS box,
      ``target_mouth_diameter`` (1,) the target's inner diameter at the mouth
      (m: what the pour must pass through; a necked jar's is half its box's),
      ``target_velocity`` (3,) — all from the SAR-Net-style pose stub
      (:mod:`pourit_gym.pose_stub`);
    * ``liquid_distance`` (3,) ``(dx, dy, valid)``: perceived horizontal offset
      (m) of where the stream crosses the estimated target-mouth height from the
      estimated mouth centre (:mod:`pourit_gym.liquid_distance`); zeros with
      ``valid = 0`` when there is no stream or no perception;
    * ``distance_confidence`` (1,) in [0, 1]: how far perception trusts that
      reading (:mod:`perception.geometry.confidence`); 0 when it is not valid;
    * ``distance_age`` (1,) s: how old the camera frame behind those two is: 0
      when the camera runs at the control rate (the default); with a slower
      ``perception_hz`` the observation repeats the last frame's reading between
      frames, its age growing by a control step each step, so a policy counts
      each reading once.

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
    ``time``, the names of the episode's liquid, containers and background, and
    ``hidden_physics``: the episode's drawn stream physics, for analysis only — a
    policy must not read it (:mod:`pourit_gym.stream_physics`).

    ## Arguments
    * ``motion``: ``"static"``, ``"linear"`` or ``"random"``.
    * ``scene``: the asset set — a shipped scene's name (``"seen"``, ``"unseen"``,
      ``"validation"``, ``"novel_probe"``), a path to a JSON scene file, a dict or a
      :class:`~pourit_gym.scene_config.SceneConfig`.
    * ``perception``: a key of :data:`perception.registry.MODELS` — ``"oracle"``
      (ground-truth mask), ``"none"``, ``"true-distance"`` (no image: the true
      particles' crossing, the control upper bound), a shipped model (``"pourit"``,
      the shipped PourIt!; ``"pourit-mitb0"``, the paper's one-stage recipe; ``"cam"``,
      ``"supervised"``, …) or ``"flow"`` (optical flow, no training) — or an object
      with ``predict(rgb)`` returning a mask (or something with ``.mask``). An
      object that also has ``predict_with_poses(rgb, K, T_world_cam, source,
      target)`` gets the camera and the estimated container
      poses with every frame, and that is called instead
      (:mod:`pourit_gym.perception_adapter`).
    * ``render_mode``: ``None`` or ``"rgb_array"``.
    * ``pose_noise``: a :class:`~pourit_gym.pose_stub.PoseNoise`.
    * ``n_units``: number of liquid particles (units of volume); ``control_hz``,
      ``physics_hz``.
    * ``perception_hz``: the camera's rate (a frame, and perception's reading of
      it, every ``control_hz / perception_hz`` control steps: a whole number);
      default ``None``, the control rate: a frame every step, as in the paper's
      10 Hz loop. 5 Hz halves the cost of a step with an image but slows the
      servo's corrections (docs/controller.md).
    * ``stream_physics``: the ranges of the hidden stream physics (a
      :class:`~pourit_gym.scene_config.StreamPhysicsSpec`, a dict of its fields, or
      ``"off"`` for the idealised stream); default: the scene's.
    * ``target_motion``: the target's peak speeds and path extent (a
      :class:`~pourit_gym.scene_config.TargetMotionSpec` or a dict); default: the scene's.

    ## Copying and pickling
    ``copy.deepcopy(env)`` and pickling re-create the env from its constructor
    arguments (the scene as resolved, a deep copy or pickle of a perception
    object): the copy is a *fresh, un-reset* env with its own PyBullet client,
    not a snapshot of the episode (a simulator's state cannot be copied whole),
    so it must be ``reset`` before it steps; ``reset(seed=s)`` on both gives the
    same episode. Closing one leaves the other alone.

    ## Version History
    * v0: initial release; since the honest-benchmark change it draws hidden
      stream physics per episode, the pose stub errs like an estimator of a
      transparent source, the wrist reading is noisy and delayed, and the
      observation carries ``distance_confidence``. Perception keys renamed to one
      key per model (``"pourit"`` is now the shipped two-stage CNN, which was
      ``"pourit_st"``; the paper's MiT-B0 recipe is ``"pourit-mitb0"``); a removed
      key fails naming its replacement. Episodes are unchanged. Since 2026-12-18
      the camera's rate is ``perception_hz`` (the control rate by default, as
      before) and the observation carries ``distance_age``. Since 2026-12-24 a
      clinging sheet's path turns smoothly from along the outer wall to straight
      down as the wall flattens (it switched at a tilt of 78.5°): episodes with a
      clinging sheet past about 66° of tilt land differently; every other draw
      is unchanged. Later that day the observation gained
      ``target_mouth_diameter`` (the draws, the world and the images unchanged).
      Since 2026-12-25 ``liquid_distance`` is lifted from the mask less its pixels
      inside the source's estimated body (radius ×1.2): liquid a glass source
      still holds is no stream (the draws, the world and the images unchanged).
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
        control_hz: float = DEFAULT_CONTROL_HZ,
        physics_hz: float = DEFAULT_PHYSICS_HZ,
        perception_hz: float | None = None,
        stream_physics: StreamPhysicsSpec | dict | str | None = None,
        target_motion: TargetMotionSpec | dict | None = None,
    ) -> None:
        if motion not in MOTION_MODES:
            raise ValueError(f"unknown motion mode {motion!r}; expected one of {MOTION_MODES}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; expected None or 'rgb_array'")
        if not (isinstance(n_units, numbers.Integral) and not isinstance(n_units, (bool, np.bool_))
                and 50 <= n_units <= 20000):
            raise ValueError(f"n_units must be an int in [50, 20000], got {n_units!r}")
        for name, value in (("control_hz", control_hz), ("physics_hz", physics_hz)):
            if not (isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
                    and np.isfinite(value)):
                raise ValueError(f"{name} must be a finite number (Hz), got {value!r}")
        if not 1.0 <= control_hz <= 60.0:
            raise ValueError(f"control_hz must be in [1, 60], got {control_hz!r}")
        if not control_hz < physics_hz <= 2000.0:
            raise ValueError(f"physics_hz must satisfy control_hz ({control_hz!r}) < physics_hz <= 2000, "
                             f"got {physics_hz!r}")
        if perception_hz is None:
            perception_hz = control_hz
        self.perception_every = perception_period(control_hz, perception_hz)  # control steps per frame
        if pose_noise is not None and not isinstance(pose_noise, PoseNoise):
            raise ValueError(f"pose_noise must be a pourit_gym.pose_stub.PoseNoise or None, got {pose_noise!r}")
        self.perception = make_perception_adapter(perception)  # torch only when a learned model is asked for
        self.motion = motion
        self.scene: SceneConfig = _with_overrides(resolve_scene(scene), stream_physics, target_motion)
        # what a copy or an unpickled env is rebuilt from (the scene as resolved: a file may not travel with it)
        self._init_kwargs: dict[str, Any] = dict(
            motion=motion, scene=self.scene, perception=perception, render_mode=render_mode, pose_noise=pose_noise,
            n_units=n_units, control_hz=control_hz, physics_hz=physics_hz,
            perception_hz=perception_hz)
        self.render_mode = render_mode
        self.n_units = n_units
        self.control_hz = float(control_hz)
        self.control_dt = 1.0 / control_hz
        self.perception_hz = float(perception_hz)
        self.substeps = int(round(physics_hz / control_hz))
        self.physics_dt = self.control_dt / self.substeps
        self.pose_stub = PoseEstimatorStub(pose_noise or PoseNoise())
        self.sampler = EpisodeSampler(self.scene, motion)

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
                "target_mouth_diameter": _box(0, 1, 1),
                "target_velocity": _box(-1, 1, 3),
                "liquid_distance": _box(-1, 1, 3),
                "distance_confidence": _box(0, 1, 1),
                "distance_age": _box(0, 60, 1),
            }
        )
        self.sim = Bullet(self.physics_dt)
        self.world = PourScene(self.sim, self.scene)
        self.renderer = LayeredRenderer(self.sim)
        self.episode: Episode | None = None
        self.last_perception: Perceived | None = None  # the reading of the last camera frame
        self._steps_since_frame = 0  # control steps since that frame
        self._liquid: Liquid | None = None
        self._frame: Frame | None = None

    # --- episode -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode. ``options`` (for data collection):

        * ``"liquid_ml"``: override the sampled volume; ``0`` gives an *empty* source
          (every random draw is the same as with liquid, so replaying the same
          actions replays the same trajectory and images, minus the liquid);
        * ``"tap"``: ``True``/``False`` — a tap scene: the robot sets the source aside
          and a faucet over the target runs (``True``) or not (``False``).
        """
        self._require_open("reset()")
        options = check_reset_options(options)  # before anything is drawn: a bad option changes no state
        super().reset(seed=seed)
        self.perception.reset()
        rng = self.np_random
        ep = self.episode = self.sampler.sample(rng, options)
        self.world.dress(ep)
        self.renderer.start_episode(ep.camera, ep.lighting, self.world.textures, self.world.static_bodies,
                                    self.world.moving_bodies, self.world.glass)
        self.target_motion = ep.target_motion
        self.pour_request = ep.pour_request
        self.time = 0.0
        self.ee_cmd = ep.ee_start
        self.tilt_cmd = 0.0
        grip = ep.source.outer_radius(np.array([ep.source.height / 2]))[0]
        self.world.robot.reset(self.ee_cmd, self.tilt_cmd, grip)
        self.world.place_containers(self.target_motion.position(self.time))
        self._liquid = Liquid(
            self.n_units,
            ep.volume_ml * 1e-6,
            ep.source,
            self.world.pour_tables[ep.source.name],
            ep.liquid,
            TargetGeometry.from_spec(ep.target, self.sampler.capacities[ep.target.name]),
            TABLE_HEIGHT,
            rng,
            tap=ep.tap,
            physics=ep.physics,
        )
        self.wrist = WristSensor(ep.physics, ep.volume_ml, np.random.default_rng(ep.sensor_seed))
        self.wrist.record(self.time, self._liquid.counts().in_source / self.n_units)
        self.pose_stub.reset(rng, ("source", "target"))
        self._frame = None
        self._estimates = self._estimate()
        self.last_perception = None
        self._counts_prev = self._liquid.counts()
        self._perceive()
        self._steps_since_frame = 0
        return self._observation(), self._info()

    def step(self, action):
        self._require_open("step()")
        if self._liquid is None:
            raise RuntimeError("call reset() before step()")
        action = check_action(action)
        self.ee_cmd, self.tilt_cmd = integrate_action(self.ee_cmd, self.tilt_cmd, action, self.control_dt)
        robot = self.world.robot
        robot.command(self.ee_cmd, self.tilt_cmd)
        for _ in range(self.substeps):
            self.sim.step()
            self.time += self.physics_dt
            src_pos, src_R = robot.held_pose()
            self._liquid.step(self.physics_dt, src_pos, src_R, self.target_motion.position(self.time))
            self.wrist.record(self.time, self._liquid.n_source / self.n_units)
        self.world.place_containers(self.target_motion.position(self.time))  # visual-only: placed for the camera
        self._frame = None
        self._estimates = self._estimate()
        self._steps_since_frame += 1
        if self._steps_since_frame >= self.perception_every:  # the camera's next frame
            self._perceive()
            self._steps_since_frame = 0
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
        src_pos, src_R = self.world.robot.held_pose()
        tgt_pos = self.target_motion.position(self.time)
        tgt_center = tgt_pos + np.array([0.0, 0.0, ep.target.height / 2])
        return {
            "source": self.pose_stub.observe(
                "source", self.time, src_pos, src_R, np.array([ep.source.height, 2 * ep.source.max_radius]),
                2 * ep.source.mouth_radius,
            ),
            "target": self.pose_stub.observe(
                "target", self.time, tgt_center, np.eye(3), np.array([ep.target.height, 2 * ep.target.max_radius]),
                2 * ep.target.mouth_radius,
            ),
        }

    def _perceive(self) -> None:
        est = self._estimates
        context = PerceptionContext(self.render_frame, self.camera, est["source"], est["target"],
                                    self._liquid.flying_positions, self.true_target_mouth, self.render_liquid_mask)
        self.last_perception = self.perception.perceive(context)

    @property
    def camera(self) -> Camera:
        """This episode's camera (``K``, ``T_world_cam``, projection); it is jittered per episode."""
        if self.episode is None:
            raise RuntimeError("call reset() first: the camera is drawn per episode")
        return self.episode.camera

    def render_frame(self, refresh: bool = False) -> Frame:
        """The camera frame at the current time (cached until the next step; ``refresh`` renders it again,
        e.g. after editing the liquid's state by hand)."""
        self._require_open("render_frame()")
        if self._liquid is None:
            raise RuntimeError("call reset() before render_frame()")
        if self._frame is None or refresh:
            particles, radii, held = self._liquid_in_view()
            self._frame = self.renderer.render(particles, radii, self.episode.liquid, self.time, held)
        return self._frame

    def render_liquid_mask(self) -> np.ndarray:
        """The current frame's ``liquid_mask`` (the stream, ground truth), without rendering the image when no
        frame was rendered this step: what the oracle perception reads."""
        self._require_open("render_liquid_mask()")
        if self._liquid is None:
            raise RuntimeError("call reset() before render_liquid_mask()")
        if self._frame is not None:
            return self._frame.liquid_mask
        return self.renderer.render_liquid_mask(*self._liquid_in_view())

    def _liquid_in_view(self) -> tuple[np.ndarray, np.ndarray, tuple]:
        """The flying particles, their radii and the held liquid, as the renderer draws them."""
        liq = self._liquid
        in_source = 0.0 if self.episode.tap is not None else liq.n_source * liq.unit_volume  # a tap's supply
        held = self.world.held_liquid(in_source, liq.n_target * liq.unit_volume)  # is not in the source
        return liq.flying_positions(), liq.radius[liq.fly], held

    def true_distance(self) -> PlanarOffset:
        """Ground-truth offset from the true particles and the true mouth (NaN without a stream)."""
        offset, valid = liquid_to_target_distance(self._liquid.flying_positions(), self.true_target_mouth())
        return PlanarOffset(offset if valid else np.full(2, np.nan))

    def _observation(self) -> dict[str, np.ndarray]:
        est = self._estimates
        seen = self.last_perception
        dist = np.array([*seen.offset, 1.0]) if seen is not None and seen.valid else np.zeros(3)

        def pose(e: PoseEstimate) -> np.ndarray:
            return np.concatenate([e.position, matrix_to_quaternion(e.rotation)])

        obs = {
            "ee_position": self.ee_cmd,
            "tilt": np.array([self.tilt_cmd]),
            "joint_positions": self.world.robot.joint_positions(),
            "source_fill": np.array([self.wrist.read(self.time)]),  # delayed and noisy, as a force sensor
            "pour_request": np.array([self.pour_request]),
            "source_pose": pose(est["source"]),
            "source_size": est["source"].size,
            "target_pose": pose(est["target"]),
            "target_size": est["target"].size,
            "target_mouth_diameter": np.array([est["target"].mouth_diameter]),
            "target_velocity": est["target"].velocity,
            "liquid_distance": dist,
            "distance_confidence": np.array([seen.confidence if seen is not None and seen.valid else 0.0]),
            "distance_age": np.array([self._steps_since_frame * self.control_dt]),
        }
        return {
            k: np.clip(v, self.observation_space[k].low, self.observation_space[k].high).astype(np.float32)
            for k, v in obs.items()
        }

    def _info(self) -> dict[str, Any]:
        f = self._liquid.counts().fractions(self.n_units)
        ep = self.episode
        seen = self.last_perception
        return {
            **f,
            "is_success": task.is_success(f["in_target"], f["spilled"], self.pour_request),
            "true_distance": self.true_distance(),
            "perceived_valid": bool(seen is not None and seen.valid),
            "flow_rate_ml_s": self._liquid.flow_rate * 1e6,
            "time": self.time,
            "liquid": ep.liquid.name,
            "source": ep.source.name,
            "target": ep.target.name,
            "background": ep.background.name,
            "hidden_physics": ep.physics.as_info(),  # for analysis only: a policy must not read it
        }

    # --- state for policies, data collection, benchmarks and tests ----------------------------
    @property
    def liquid(self) -> Liquid:
        """The episode's liquid units (counts, flying particles)."""
        if self._liquid is None:
            raise RuntimeError("call reset() first")
        return self._liquid

    def true_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Ground-truth (centre, rotation in the NOCS convention) of both containers, world frame."""
        src_pos, src_R = self.world.robot.held_pose()
        tgt = self.target_motion.position(self.time) + np.array([0.0, 0.0, self.episode.target.height / 2])
        return {"source": (src_pos, src_R @ BODY_TO_NOCS), "target": (tgt, BODY_TO_NOCS.copy())}

    def pose_estimates(self) -> dict[str, PoseEstimate]:
        """The pose stub's current estimates (what the observation carries)."""
        return dict(self._estimates)

    def true_target_mouth(self) -> np.ndarray:
        """Centre of the target's true mouth, world frame."""
        height = self.episode.target.height
        center = self.target_motion.position(self.time) + np.array([0.0, 0.0, height / 2])
        return mouth_center(center, BODY_TO_NOCS, height)

    def render(self):
        if self.render_mode == "rgb_array":
            return self.render_frame().rgb.copy()
        return None

    def close(self) -> None:
        if getattr(self, "sim", None) is not None:
            self.sim.close()
            self.sim = None

    def _require_open(self, call: str) -> None:
        if self.sim is None:
            raise gym.error.ClosedEnvironmentError(f"{call} on a closed PourEnv: its simulator is gone after "
                                                   "close(); make a new env")

    def __reduce__(self):
        """Pickling and ``copy.deepcopy``: a fresh env from the same constructor arguments (see the class doc)."""
        return (_rebuild, (type(self), self._init_kwargs, self.spec))


def _rebuild(cls: type[PourEnv], kwargs: dict[str, Any], spec: Any) -> PourEnv:
    """A copied or unpickled env: built anew, with its own simulator, keeping the id it was made with."""
    env = cls(**kwargs)
    env.spec = spec
    return env
