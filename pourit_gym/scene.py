"""The world's bodies: built once per env, dressed and placed for each episode.

Building bodies is the slow part of PyBullet and leaks if repeated, so every
container of the scene, the faucet and the distractors exist from the start;
an episode shows the ones it uses and parks the rest out of view
(:meth:`PourScene.dress`). The containers are visual only — the liquid's
collisions are analytic (:mod:`pourit_gym.liquid`) — so they are placed once
per control step, for the camera (:meth:`PourScene.place_containers`).
"""

from __future__ import annotations

import numpy as np

from .backdrop import NEUTRAL, PlaneTexture, plane_texture
from .bullet import Bullet
from .containers import PourTable, build_pour_table, revolution_mesh
from .contents import CONTENTS_SOURCE, CONTENTS_TARGET, ContentsShape, HeldLiquid
from .control import TABLE_HEIGHT
from .episode import N_DISTRACTORS, Episode
from .robot import Panda
from .rotations import matrix_to_quaternion
from .scene_config import SceneConfig

WALL_X = -0.48  # the wall's front face, behind the robot
FAUCET_HEIGHT = 0.3
PARKED = np.array([0.0, 0.0, -5.0])  # where unused bodies wait, out of every view
IDENTITY = np.array([0.0, 0.0, 0.0, 1.0])
GLASS_BODY = np.array([0.92, 0.92, 0.92, 1.0])  # glass is rendered white: its pass gives the shading, not the tint


class PourScene:
    """Table, wall, robot, every container of the scene config, faucet and distractors in one simulator."""

    def __init__(self, sim: Bullet, config: SceneConfig) -> None:
        self.sim, self.config = sim, config
        self.table = sim.create_box(np.array([0.9, 0.9, 0.02]), np.array([0.35, 0.0, TABLE_HEIGHT - 0.02]), np.ones(4))
        self.wall = sim.create_box(np.array([0.02, 1.6, 0.9]), np.array([WALL_X - 0.02, 0.0, 0.6]), np.ones(4))
        self.robot = Panda(sim, np.array([0.0, 0.0, TABLE_HEIGHT]))
        self.source_bodies: dict[str, int] = {}
        self.target_bodies: dict[str, int] = {}
        self.glass_tints: dict[int, np.ndarray] = {}  # every glass container's body -> its tint
        self.contents_shapes: dict[int, ContentsShape] = {}  # every container's body -> its interior
        for bodies, specs, z_offset in ((self.source_bodies, config.sources, lambda s: -s.height / 2),
                                        (self.target_bodies, config.targets, lambda s: 0.0)):
            for spec in specs:
                v, f = revolution_mesh(spec, z_offset=z_offset(spec))
                body = sim.create_mesh(v, f, GLASS_BODY if spec.is_glass else np.array([*spec.color, 1.0]))
                bodies[spec.name] = body
                self.contents_shapes[body] = ContentsShape.of(spec, z_offset(spec))
                if spec.is_glass:
                    self.glass_tints[body] = np.asarray(spec.color, np.float32)
        self._source_pose: tuple[np.ndarray, np.ndarray] | None = None  # as last placed (place_containers)
        self._target_position: np.ndarray | None = None
        self.pour_tables: dict[str, PourTable] = {s.name: build_pour_table(s) for s in config.sources}
        self.faucet = sim.create_cylinder(0.012, FAUCET_HEIGHT, PARKED, np.array([0.55, 0.57, 0.6, 1.0]))
        self.distractors: list[int] = []
        for i in range(N_DISTRACTORS):
            if i % 2:
                body = sim.create_cylinder(0.03, 0.1, PARKED, np.array([0.5, 0.5, 0.5, 1]))
            else:
                body = sim.create_box(np.array([0.04, 0.03, 0.05]), PARKED, np.array([0.5, 0.5, 0.5, 1]))
            self.distractors.append(body)
        self.source_body: int | None = None  # the episode's containers (set by dress)
        self.target_body: int | None = None
        self.textures: list[PlaneTexture] = []  # the episode's table and wall textures as the camera sees them

    @property
    def static_bodies(self) -> list[int]:
        """Bodies that do not move within an episode (rendered once per episode)."""
        return [self.table, self.wall, self.faucet, *self.distractors]

    @property
    def moving_bodies(self) -> list[int]:
        return [self.robot.body, self.source_body, self.target_body]

    @property
    def glass(self) -> dict[int, np.ndarray]:
        """The episode's glass containers (body -> tint), for the renderer."""
        return {b: self.glass_tints[b] for b in (self.source_body, self.target_body) if b in self.glass_tints}

    def held_liquid(self, source_volume: float, target_volume: float) -> tuple[HeldLiquid, ...]:
        """What the episode's containers hold (m^3 each), where they were last placed, for the renderer."""
        if self._source_pose is None or self._target_position is None:
            raise RuntimeError("place_containers() before held_liquid()")
        src_pos, src_R = self._source_pose
        return (
            HeldLiquid(self.contents_shapes[self.source_body], src_pos, src_R, source_volume, CONTENTS_SOURCE),
            HeldLiquid(self.contents_shapes[self.target_body], self._target_position, np.eye(3), target_volume,
                       CONTENTS_TARGET),
        )

    def dress(self, episode: Episode) -> None:
        """Colour and texture the backdrop, place the distractors and the faucet, show the episode's containers."""
        bg = episode.background
        self.textures = []
        x_axis, y_axis, z_axis = np.eye(3)
        for body, color, texture, origin, u_axis, v_axis in (
            (self.table, bg.table_color, bg.table_texture, np.array([0.0, 0.0, TABLE_HEIGHT]), x_axis, y_axis),
            (self.wall, bg.wall_color, bg.wall_texture, np.array([WALL_X, 0.0, 0.0]), y_axis, -z_axis),
        ):
            if texture is None:
                self.sim.set_color(body, np.array([*color, 1.0]))
            else:
                self.sim.set_color(body, np.array([NEUTRAL, NEUTRAL, NEUTRAL, 1.0]))
                self.textures.append(plane_texture(episode.camera, body, texture, origin, u_axis, v_axis))
        for body, placement in zip(self.distractors, episode.distractors):
            if placement is None:
                self.sim.set_pose(body, PARKED, IDENTITY)
            else:
                self.sim.set_pose(body, placement.position, placement.quaternion)
                self.sim.set_color(body, placement.color)
        for bodies, chosen in ((self.source_bodies, episode.source.name), (self.target_bodies, episode.target.name)):
            for name, body in bodies.items():
                if name != chosen:
                    self.sim.set_pose(body, PARKED, IDENTITY)
        self.source_body = self.source_bodies[episode.source.name]
        self.target_body = self.target_bodies[episode.target.name]
        if episode.tap is None:
            self.sim.set_pose(self.faucet, PARKED, IDENTITY)
        else:
            self.sim.set_pose(self.faucet, episode.tap.outlet + np.array([0.0, 0.0, FAUCET_HEIGHT / 2]), IDENTITY)

    def place_containers(self, target_position: np.ndarray) -> None:
        """The source where the hand holds it, the target (bottom centre) at ``target_position``."""
        src_pos, src_R = self.robot.held_pose()
        self.sim.set_pose(self.source_body, src_pos, matrix_to_quaternion(src_R))
        self.sim.set_pose(self.target_body, target_position, IDENTITY)
        self._source_pose = (np.array(src_pos, float), np.array(src_R, float))
        self._target_position = np.array(target_position, float)
