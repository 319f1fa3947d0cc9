"""Camera frames: the layered TinyRenderer pass, the backdrop textures and the liquid composited on top.

The table, wall, faucet and distractors never move within an episode, so they
are rendered (and textured) once per episode; each frame renders only the
robot and the containers and merges the two layers by depth. The result is the
image a single TinyRenderer pass over the whole scene gives
(:meth:`LayeredRenderer.render_single_pass`, which the tests compare against),
at about half the cost (measured by ``benchmarks/sim_speed.py``). Glass containers
are left out of that pass and rendered alone; the frame is then built back to
front: the scene, the liquid each container holds (:mod:`pourit_gym.contents`),
the stream drawn from the particles' projections (:mod:`pourit_gym.liquid_render`),
and the glass over whatever it is in front of (:mod:`pourit_gym.glass`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .backdrop import PlaneTexture, apply_textures
from .bullet import Bullet
from .camera import Camera
from .contents import CONTENTS_NONE, HeldLiquid, composite_contents, draw_contents
from .episode import Lighting
from .glass import composite_glass
from .liquid_render import composite_liquid, occlude_stream, rasterise_stream
from .scene import IDENTITY, PARKED
from .scene_config import LiquidSpec

Layer = tuple[np.ndarray, np.ndarray, np.ndarray]  # rgb, metric depth, segmentation


@dataclass
class Frame:
    """One camera frame with everything the simulator knows about it."""

    rgb: np.ndarray  # (H, W, 3) uint8, liquid composited
    depth: np.ndarray  # (H, W) float32 metric depth of the scene, glass included (liquid not included)
    segmentation: np.ndarray  # (H, W) int32 PyBullet body id, -1 background
    liquid_mask: np.ndarray  # (H, W) bool: visible liquid outside both containers (the stream)
    time: float
    contents: np.ndarray | None = None  # (H, W) uint8: visible held liquid, pourit_gym.contents.CONTENTS_* labels

    def __post_init__(self) -> None:
        if self.contents is None:
            self.contents = np.zeros(self.liquid_mask.shape, np.uint8)

    @property
    def contents_mask(self) -> np.ndarray:
        """(H, W) bool: liquid held in either container, visible through glass or the mouth (not the stream)."""
        return self.contents != CONTENTS_NONE


class LayeredRenderer:
    """Renders one episode's frames; :meth:`start_episode` gives it the camera, light and bodies."""

    def __init__(self, sim: Bullet) -> None:
        self.sim = sim
        self.camera: Camera | None = None
        self.lighting: Lighting | None = None
        self.textures: list[PlaneTexture] = []
        self.static_bodies: list[int] = []
        self.moving_bodies: list[int] = []
        self.glass: dict[int, np.ndarray] = {}  # glass bodies among the moving ones -> their tint
        self._static_layer: Layer | None = None

    def start_episode(self, camera: Camera, lighting: Lighting, textures: list[PlaneTexture],
                      static_bodies: list[int], moving_bodies: list[int],
                      glass: dict[int, np.ndarray] | None = None) -> None:
        """``glass``: which of ``moving_bodies`` are glass, with their tints (colour in [0, 1])."""
        self.camera, self.lighting, self.textures = camera, lighting, textures
        self.static_bodies, self.moving_bodies = list(static_bodies), list(moving_bodies)
        self.glass = {b: np.asarray(t, np.float32) for b, t in (glass or {}).items()}
        unknown = set(self.glass) - set(self.moving_bodies)
        if unknown:
            raise ValueError(f"glass bodies {sorted(unknown)} are not among the moving bodies {self.moving_bodies}")
        self._static_layer = None

    def _render_without(self, hide: list[int]) -> Layer:
        """Render with ``hide`` moved out of view, then put them back exactly where they were."""
        poses = [self.sim.get_pose(b) for b in hide]
        for b in hide:
            self.sim.set_pose(b, PARKED, IDENTITY)
        cam = self.camera
        rgb, depth_buf, seg = self.sim.render(cam.width, cam.height, cam.view_matrix, cam.projection_matrix,
                                              **self.lighting.render_kwargs())
        for b, (pos, quat) in zip(hide, poses):
            self.sim.set_pose(b, pos, quat)
        return rgb, cam.linear_depth(depth_buf), seg

    def _apply_gain(self, rgb: np.ndarray) -> np.ndarray:
        if self.lighting.gain == 1.0:
            return rgb
        return np.clip(rgb.astype(np.float32) * self.lighting.gain, 0, 255).astype(np.uint8)

    def render_scene(self) -> Layer:
        """The scene without liquid and without glass: the cached static layer merged by depth with the
        moving bodies that are not glass."""
        if self.camera is None:
            raise RuntimeError("call reset() before rendering")
        if self._static_layer is None:
            rgb, depth, seg = self._render_without(self.moving_bodies)
            self._static_layer = (apply_textures(rgb, seg, self.textures), depth, seg)
        s_rgb, s_depth, s_seg = self._static_layer
        d_rgb, d_depth, d_seg = self._render_without(self.static_bodies + list(self.glass))
        front = (d_seg >= 0) & (d_depth < s_depth)
        rgb = np.where(front[..., None], d_rgb, s_rgb)
        depth = np.where(front, d_depth, s_depth)
        seg = np.where(front, d_seg, s_seg)
        return self._apply_gain(rgb), depth, seg

    def render_glass(self) -> Layer:
        """The glass bodies alone (shading, depth, ids); -1 / far elsewhere."""
        others = [b for b in self.static_bodies + self.moving_bodies if b not in self.glass]
        return self._render_without(others)

    def render_single_pass(self) -> Layer:
        """The same scene in one TinyRenderer pass (textured, gain applied, glass drawn opaque): the reference
        for the layers' depth, ids and every pixel that shows neither glass nor liquid."""
        rgb, depth, seg = self._render_without([])
        return self._apply_gain(apply_textures(rgb, seg, self.textures)), depth, seg

    def _held_layers(self, depth: np.ndarray, held: tuple[HeldLiquid, ...]) -> tuple[list, np.ndarray]:
        """The held liquid's layers (label, layer), far to near, and the nearest surface of the scene and them."""
        layers = [(h.label, draw_contents(self.camera, depth, h)) for h in held]
        layers = [(label, layer) for label, layer in layers if layer is not None]
        layers.sort(key=lambda item: -float(np.min(item[1].depth)))  # far to near
        near = depth.copy()
        for _, layer in layers:
            near = np.minimum(near, layer.depth)
        return layers, near

    def render(self, particles: np.ndarray, radii: np.ndarray, liquid: LiquidSpec, time: float,
               held: tuple[HeldLiquid, ...] = ()) -> Frame:
        """A frame with the flying ``particles`` (N, 3) of ``radii`` (N,) and the ``held`` liquid, as ``liquid``."""
        rgb, depth, seg = self.render_scene()
        cam = self.camera
        labels = np.zeros(depth.shape, np.uint8)
        layers, near = self._held_layers(depth, held)  # near: the scene's surface, or the contents in front of it
        for label, layer in layers:
            rgb = composite_contents(rgb, layer, liquid)
            labels[layer.coverage >= 0.5] = label
        stream_cov, stream_depth = rasterise_stream(cam, depth.shape, particles, radii)
        coverage, mask = occlude_stream(stream_cov, stream_depth, near)
        rgb = composite_liquid(rgb, coverage, liquid)
        labels[mask] = CONTENTS_NONE  # the stream in front of the contents hides them
        if self.glass:
            g_rgb, g_depth, g_seg = self.render_glass()
            front = (g_seg >= 0) & (g_depth < np.minimum(near, np.where(coverage > 0, stream_depth, np.inf)))
            rgb = composite_glass(rgb, front, g_rgb, g_depth, g_seg, self.glass)
            in_front = (g_seg >= 0) & (g_depth < depth)
            depth = np.where(in_front, g_depth, depth)
            seg = np.where(in_front, g_seg, seg)
        return Frame(rgb, depth, seg, mask, time, labels)

    def render_liquid_mask(self, particles: np.ndarray, radii: np.ndarray,
                           held: tuple[HeldLiquid, ...] = ()) -> np.ndarray:
        """The ``liquid_mask`` that :meth:`render` gives for the same arguments, without the image: no glass pass
        (glass never hides the stream from the mask) and no compositing — what the oracle reads (on the glass scene
        ``novel_probe`` an oracle step went from 56 to 45–50 ms; without glass in view the saving is small)."""
        _, depth, _ = self.render_scene()
        _, near = self._held_layers(depth, held)
        stream_cov, stream_depth = rasterise_stream(self.camera, depth.shape, particles, radii)
        return occlude_stream(stream_cov, stream_depth, near)[1]
