"""Particle liquid: a pour-rate model in the source, ballistic particles outside.

Why not PyBullet spheres: a falling stream is coherent, so particle–particle
contacts add cost (they dominate PyBullet's step time) without adding realism.
Here the liquid is a fixed number of equal *units* of volume:

* **In the source** a unit is just counted. Each step the source's tilt gives,
  from its :class:`~pourit_gym.containers.PourTable`, how much it can hold below
  its lowest mouth point; the excess stands as a head ``h`` over the lip and
  leaves at the weir discharge of a circular lip,
  ``Q = C_d·(π/4)·√(2g)·√(2r)·h²`` (capped by the flow of a mouth running
  half full, air entering through the other half, ``½·C_d·πr²·√(2gh)``) —
  so the rate follows geometry, tilt and fill level.
* **In flight** a unit is a particle leaving the lip at ``c·√(2gh)`` plus
  the lip's own velocity — toward the spout side, horizontally (or ``α`` below
  it) up to 90° of tilt, turning to straight down at 180° — integrated exactly
  as ballistic motion. A sheet slower than the separation speed clings to the
  outer wall and leaves lower down (the teapot effect). ``c``, ``α``, the
  separation speed, the flow scale and the glug of a necked source are the
  episode's hidden :class:`~pourit_gym.stream_physics.StreamPhysics`.
* **Collisions** with the target are analytic on its profile: crossing the
  mouth plane inside the inner radius lands the unit in the target; crossing it
  on the rim splashes (bounces up with a random radial kick, so it may fall in or
  out); hitting the outer wall bounces it away; the table or leaving the
  workspace spills it. Settled units are retired (counted, no longer simulated).
* **Overflow**: units beyond the target's capacity spill.

Every unit is in exactly one state at every step, so
``in_source + in_flight + in_target + spilled == n_units`` holds exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .containers import PourTable
from .scene_config import ContainerSpec, LiquidSpec
from .stream_physics import StreamPhysics

GRAVITY = 9.81
WORKSPACE_HALF = 2.0


@dataclass
class LiquidCounts:
    in_source: int
    in_flight: int
    in_target: int
    spilled: int

    def fractions(self, n_units: int) -> dict[str, float]:
        return {
            "in_source": self.in_source / n_units,
            "in_flight": self.in_flight / n_units,
            "in_target": self.in_target / n_units,
            "spilled": self.spilled / n_units,
            "poured": 1.0 - self.in_source / n_units,
        }


def weir_flow(head: float, mouth_radius: float, coefficient: float) -> float:
    """Discharge (m^3/s) over a circular lip with ``head`` metres of liquid above its lowest point."""
    if head <= 0.0:
        return 0.0
    weir = coefficient * (np.pi / 4) * np.sqrt(2 * GRAVITY) * np.sqrt(2 * mouth_radius) * head**2
    # a mouth running full must also let air in: about half of it carries liquid
    orifice = 0.5 * coefficient * np.pi * mouth_radius**2 * np.sqrt(2 * GRAVITY * head)
    return float(min(weir, orifice))


# a clinging sheet follows a wall that descends at least this steeply (sine of its slope: 23.6°), drips straight
# down from a horizontal one, and blends the two in between (centred on the 11.5° where it used to switch)
CLING_FULL_DESCENT = 0.4


@dataclass(frozen=True)
class TargetGeometry:
    """The target's collision profile in its own upright frame (origin: bottom centre)."""

    heights: np.ndarray
    outer_radii: np.ndarray
    wall: float
    capacity: float

    @classmethod
    def from_spec(cls, spec: ContainerSpec, capacity: float) -> TargetGeometry:
        prof = np.asarray(spec.profile, dtype=float)
        return cls(prof[:, 0], prof[:, 1], spec.wall, capacity)

    @property
    def height(self) -> float:
        return float(self.heights[-1])

    @property
    def rim_outer(self) -> float:
        return float(self.outer_radii[-1])

    @property
    def mouth_radius(self) -> float:
        return float(self.outer_radii[-1] - self.wall)


@dataclass(frozen=True)
class Tap:
    """A faucet over the target (the paper's tap scenes): on or off for the whole episode."""

    outlet: np.ndarray
    on: bool
    flow: float = 25e-6  # m^3/s
    exit_speed: float = 0.4  # m/s


class Liquid:
    """The units of one episode's liquid and their states."""

    def __init__(
        self,
        n_units: int,
        volume: float,
        source_spec: ContainerSpec,
        pour_table: PourTable,
        liquid: LiquidSpec,
        target: TargetGeometry,
        table_height: float,
        rng: np.random.Generator,
        tap: Tap | None = None,
        physics: StreamPhysics | None = None,
    ) -> None:
        if n_units < 1:
            raise ValueError(f"n_units must be >= 1, got {n_units}")
        self.n_units = n_units
        self.unit_volume = volume / n_units
        self.source_spec = source_spec
        self.table = pour_table
        self.liquid = liquid
        self.target = target
        self.table_height = table_height
        self.rng = rng
        self.tap = tap
        self.physics = physics or StreamPhysics()
        self.time = 0.0
        self.pos = np.zeros((n_units, 3))
        self.vel = np.zeros((n_units, 3))
        self.radius = np.zeros(n_units)
        self.fly = np.zeros(0, dtype=np.int64)
        self.emitted = 0
        self.n_target = 0
        self.n_spilled = 0
        self._pending = 0.0
        self.flow_rate = 0.0
        self._prev_lip: np.ndarray | None = None
        self._prev_target: np.ndarray | None = None

    # --- accounting -----------------------------------------------------------------
    @property
    def n_source(self) -> int:
        return self.n_units - self.emitted

    def counts(self) -> LiquidCounts:
        return LiquidCounts(self.n_source, int(self.fly.size), self.n_target, self.n_spilled)

    def flying_positions(self) -> np.ndarray:
        return self.pos[self.fly]

    # --- one step ---------------------------------------------------------------------
    def step(
        self,
        dt: float,
        source_position: np.ndarray,
        source_rotation: np.ndarray,
        target_position: np.ndarray,
    ) -> None:
        """Advance by ``dt``: emit from the source pose (or the tap), fly, collide, retire."""
        if self.tap is None:
            self._emit(dt, source_position, source_rotation)
        elif self.tap.on:
            self._emit_tap(dt)
        if self.fly.size:
            self._fly(dt, target_position)
        self._prev_target = target_position.copy()
        self.time += dt

    def spout(
        self, source_position: np.ndarray, rotation: np.ndarray
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """Tilt (deg), world lip point, exit direction and the lip's tangent (world).

        The lip is the lowest point of the mouth circle (the mouth's centre once
        the source is upside down). Liquid leaves it toward the spout side,
        the episode's exit angle below horizontal up to 90° of tilt, turning to
        straight down at 180°.
        """
        ux, uy, uz = rotation[2]  # world-up in the body frame
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, uz))))
        norm = math.hypot(ux, uy)
        sx, sy = (-ux / norm, -uy / norm) if norm > 1e-9 else (1.0, 0.0)
        spec = self.source_spec
        r = spec.mouth_radius * min(1.0, math.sin(math.radians(tilt)) * 2.0) if tilt > 90.0 else spec.mouth_radius
        lip = source_position + rotation @ np.array([r * sx, r * sy, spec.height / 2])
        axis = rotation[:, 2]
        ah = math.hypot(axis[0], axis[1])
        if ah > 1e-9:
            hx, hy = axis[0] / ah, axis[1] / ah
        else:
            side_w = rotation @ np.array([sx, sy, 0.0])
            hn = max(math.hypot(side_w[0], side_w[1]), 1e-9)
            hx, hy = side_w[0] / hn, side_w[1] / hn
        phi = math.radians(min(max(tilt - 90.0, 0.0) + self.physics.exit_angle_deg, 90.0))
        exit_dir = np.array([math.cos(phi) * hx, math.cos(phi) * hy, -math.sin(phi)])
        tangent = rotation @ np.array([-sy, sx, 0.0])
        return tilt, lip, exit_dir, tangent

    def _emit(self, dt: float, source_position: np.ndarray, rotation: np.ndarray) -> None:
        tilt, lip, out, lateral = self.spout(source_position, rotation)
        lip_vel = np.zeros(3) if self._prev_lip is None else (lip - self._prev_lip) / dt
        self._prev_lip = lip
        volume = self.n_source * self.unit_volume
        cap, area = self.table.at(tilt)
        if volume <= cap:  # fast path: everything stays below the lip
            self.flow_rate = 0.0
            self._pending = 0.0
            return
        r_m = self.source_spec.mouth_radius
        head = min(max(volume - cap, 0.0) / area, r_m)
        phys = self.physics
        coefficient = self.liquid.flow_coefficient * phys.flow_scale
        self.flow_rate = weir_flow(head, r_m, coefficient) * phys.flow_factor(self.time) if volume > 0 else 0.0
        if self.flow_rate <= 0.0:
            self._pending = 0.0
            return
        self._pending += self.flow_rate * dt / self.unit_volume
        k = min(int(self._pending), self.n_source)
        if k == 0:
            return
        self._pending -= k
        speed = phys.exit_coefficient * np.sqrt(2 * GRAVITY * head)
        r_stream = float(np.clip(np.sqrt(self.flow_rate / (np.pi * max(speed, 0.05))), 0.001, 0.008))
        half_width = min(np.sqrt(max(2 * r_m * head - head**2, 0.0)), r_m) * 0.5
        idx = np.arange(self.emitted, self.emitted + k)
        release = lip + out * (self.source_spec.wall + r_stream)
        cling = phys.cling(speed)
        if cling > 0.0:  # the teapot effect: the slower the sheet, the farther it follows the outer wall
            cling_release, cling_out = self._clinging(lip, rotation, r_stream)
            release = (1.0 - cling) * release + cling * cling_release
            out = (1.0 - cling) * out + cling * cling_out
            out = out / np.linalg.norm(out)
        v0 = out * speed + lip_vel
        stagger = (np.arange(k) + self.rng.random(k)) / k * dt
        # the sheet leaving a wide lip contracts to a round stream within a few mm
        jitter = self.rng.uniform(-1.0, 1.0, k) * min(half_width, r_stream)
        self.pos[idx] = release + lateral * jitter[:, None] + v0 * stagger[:, None]
        self.pos[idx, 2] += -0.5 * GRAVITY * stagger**2
        self.vel[idx] = v0
        self.vel[idx, 2] -= GRAVITY * stagger
        self.radius[idx] = r_stream
        self.fly = np.concatenate([self.fly, idx])
        self.emitted += k

    def _clinging(self, lip: np.ndarray, rotation: np.ndarray, r_stream: float) -> tuple[np.ndarray, np.ndarray]:
        """Where, and in which direction, a sheet that clung to the outer wall leaves it.

        It runs ``cling_drop`` from the lip and falls off there, its velocity turned
        along its path: down the outside of the wall (toward the base) while the wall
        descends steeply, turning smoothly to straight down as the wall flattens (the
        sheet then hangs from an overhang and drips) and straight down once the wall
        no longer descends (tilted past 90°). The turn is a blend, not a switch: a
        switch (it was one, at a wall 11.5° below horizontal, a tilt of 78.5°) moved
        a clinging sheet's landing by up to 10 cm within a degree of tilt, a jump no
        real sheet makes and no controller can follow.
        """
        along_wall = -rotation[:, 2]  # from the mouth toward the base, on the outside
        descent = max(-float(along_wall[2]), 0.0)  # sine of the wall's slope below horizontal
        w = min(descent / CLING_FULL_DESCENT, 1.0)  # 1: the sheet follows the wall; 0: it drips straight down
        path = w * along_wall + (1.0 - w) * np.array([0.0, 0.0, -1.0])
        path = path / np.linalg.norm(path)
        ux, uy, _ = rotation[2]
        norm = math.hypot(ux, uy)
        sx, sy = (-ux / norm, -uy / norm) if norm > 1e-9 else (1.0, 0.0)
        outward = rotation @ np.array([sx, sy, 0.0])
        release = lip + path * self.physics.cling_drop + outward * (self.source_spec.wall + r_stream)
        return release, path

    def _emit_tap(self, dt: float) -> None:
        """A running tap: a constant flow straight down from its outlet (its reservoir is the units)."""
        tap = self.tap
        self.flow_rate = tap.flow if self.n_source > 0 else 0.0
        self._pending += self.flow_rate * dt / self.unit_volume
        k = min(int(self._pending), self.n_source)
        if k == 0:
            return
        self._pending -= k
        idx = np.arange(self.emitted, self.emitted + k)
        stagger = (np.arange(k) + self.rng.random(k)) / k * dt
        v0 = np.array([0.0, 0.0, -tap.exit_speed])
        r_stream = float(np.clip(np.sqrt(tap.flow / (np.pi * tap.exit_speed)), 0.001, 0.008))
        self.pos[idx] = tap.outlet + v0 * stagger[:, None]
        self.pos[idx, :2] += self.rng.uniform(-1.0, 1.0, (k, 2)) * 0.5 * r_stream
        self.pos[idx, 2] -= 0.5 * GRAVITY * stagger**2
        self.vel[idx] = v0
        self.vel[idx, 2] -= GRAVITY * stagger
        self.radius[idx] = r_stream
        self.fly = np.concatenate([self.fly, idx])
        self.emitted += k

    def _fly(self, dt: float, target_position: np.ndarray) -> None:
        fly = self.fly
        p0, v0 = self.pos[fly], self.vel[fly]
        p1 = p0 + v0 * dt
        p1[:, 2] -= 0.5 * GRAVITY * dt * dt
        v1 = v0.copy()
        v1[:, 2] -= GRAVITY * dt
        tgt = self.target
        prev_base = target_position if self._prev_target is None else self._prev_target
        r0 = p0 - prev_base
        r1 = p1 - target_position
        H = tgt.height
        crossing = (r0[:, 2] > H) & (r1[:, 2] <= H)
        frac = np.where(crossing, (r0[:, 2] - H) / np.maximum(r0[:, 2] - r1[:, 2], 1e-12), 0.0)
        xc = r0[:, :2] + frac[:, None] * (r1[:, :2] - r0[:, :2])
        rho_c = np.hypot(xc[:, 0], xc[:, 1])
        into = crossing & (rho_c < tgt.mouth_radius)
        rim = crossing & ~into & (rho_c <= tgt.rim_outer)
        rho1 = np.hypot(r1[:, 0], r1[:, 1])
        r_out = np.interp(r1[:, 2], tgt.heights, tgt.outer_radii)
        wall = (r1[:, 2] > 0) & (r1[:, 2] <= H) & (rho1 < r_out) & ~into & ~rim
        if rim.any():
            self._splash(rim, r1, p1, v1, target_position, xc, rho_c)
        if wall.any():
            self._bounce_off_wall(wall, r1, p1, v1, target_position, r_out, rho1)
        spilled = ~into & (
            (p1[:, 2] <= self.table_height) | (np.abs(p1[:, 0]) > WORKSPACE_HALF) | (np.abs(p1[:, 1]) > WORKSPACE_HALF)
        )
        self.pos[fly], self.vel[fly] = p1, v1
        self.n_target += int(into.sum())
        self.n_spilled += int(spilled.sum())
        overflow = self.n_target - int(tgt.capacity / self.unit_volume)
        if overflow > 0:  # the target is full: what comes in runs over the rim
            self.n_target -= overflow
            self.n_spilled += overflow
        self.fly = fly[~(into | spilled)]

    def _splash(self, rim, r1, p1, v1, base, xc, rho_c) -> None:
        """A unit hitting the rim bounces up and is thrown inward or outward at random."""
        n = int(rim.sum())
        radial = xc[rim] / np.maximum(rho_c[rim], 1e-9)[:, None]
        speed = np.linalg.norm(v1[rim], axis=1)
        sign = np.where(self.rng.random(n) < 0.5, -1.0, 1.0)
        kick = (0.15 + 0.25 * self.rng.random(n)) * speed * sign
        v = v1[rim]
        v[:, 2] = 0.3 * np.abs(v[:, 2])
        v[:, :2] = 0.5 * v[:, :2] + radial * kick[:, None]
        v1[rim] = v
        p = p1[rim]
        p[:, :2] = base[:2] + xc[rim]
        p[:, 2] = base[2] + self.target.height + 1e-3
        p1[rim] = p

    def _bounce_off_wall(self, wall, r1, p1, v1, base, r_out, rho1) -> None:
        """Liquid hitting the outside of the target's wall runs off it, outward."""
        radial = r1[wall, :2] / np.maximum(rho1[wall], 1e-9)[:, None]
        p = p1[wall]
        p[:, :2] = base[:2] + radial * (r_out[wall] + 1e-3)[:, None]
        p1[wall] = p
        v = v1[wall]
        vr = np.sum(v[:, :2] * radial, axis=1)
        v[:, :2] -= (1.3 * np.minimum(vr, 0.0))[:, None] * radial
        v[:, :2] *= 0.5
        v1[wall] = v
