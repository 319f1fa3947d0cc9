"""Container geometry derived from a :class:`ContainerSpec` profile.

One profile gives the render mesh, the capacity, and the table the pour model
needs: for each tilt angle, how high the free surface stands for a given volume.
A source container's body frame has its origin at the container centre (mid
height on the axis, where the gripper holds it), ``z`` along the axis; a target's
origin is the centre of its bottom.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene_config import ContainerSpec

TILT_TABLE_DEG = np.arange(0.0, 181.0, 2.0)


def revolution_mesh(spec: ContainerSpec, z_offset: float, segments: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Open-topped shell with walls of ``spec.wall`` thickness, as (vertices, triangles)."""
    prof = np.asarray(spec.profile, dtype=float)
    outer = prof.copy()
    inner = prof[::-1].copy()
    inner[:, 1] -= spec.wall
    inner[-1, 0] = min(spec.wall, prof[-1, 0] * 0.5)  # inner floor sits on the bottom's thickness
    rings = np.concatenate([[[0.0, 0.0]], outer, inner, [[inner[-1, 0], 0.0]]])  # closed outline
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    verts = np.concatenate(
        [np.stack([r * np.cos(ang), r * np.sin(ang), np.full_like(ang, z + z_offset)], -1) for z, r in rings]
    )
    tris = []
    for i in range(len(rings) - 1):
        for k in range(segments):
            a, b = i * segments + k, i * segments + (k + 1) % segments
            c, d = a + segments, b + segments
            tris += [(a, b, d), (a, d, c), (a, d, b), (a, c, d)]  # both windings: no back-face holes
    return verts.astype(np.float64), np.asarray(tris, dtype=np.int64)


@dataclass(frozen=True)
class PourTable:
    """What a tilted container can hold, per tilt in ``TILT_TABLE_DEG``.

    ``capacity[i]`` is the interior volume below the lowest mouth point at tilt
    i; ``surface_area[i]`` is the free-surface area at that level (dV/dh there),
    which turns a volume in excess of capacity into a head over the lip. Both are
    integrated over a grid of interior points, so any profile works.
    """

    capacity: np.ndarray  # (n_tilts,) m^3
    surface_area: np.ndarray  # (n_tilts,) m^2

    def at(self, tilt_deg: float) -> tuple[float, float]:
        """(capacity, surface area) at ``tilt_deg``, linearly interpolated."""
        pos = min(max(tilt_deg, 0.0), 179.999) / 2.0  # TILT_TABLE_DEG has a 2° spacing
        i = int(pos)
        f = pos - i
        cap, area = self.capacity, self.surface_area
        return float(cap[i] + f * (cap[i + 1] - cap[i])), float(area[i] + f * (area[i + 1] - area[i]))


def interior_points(spec: ContainerSpec, resolution: float = 0.0025) -> tuple[np.ndarray, float]:
    """Grid points inside the container (bottom at z=0) and the volume of one grid cell."""
    r_max = spec.max_radius - spec.wall
    xs = np.arange(-r_max, r_max + 1e-9, resolution)
    zs = np.arange(spec.wall + resolution / 2, spec.height, resolution)
    gx, gy, gz = np.meshgrid(xs, xs, zs, indexing="ij")
    inside = np.hypot(gx, gy) < spec.outer_radius(gz) - spec.wall
    return np.stack([gx[inside], gy[inside], gz[inside]], -1), resolution**3


def capacity(spec: ContainerSpec) -> float:
    """Upright capacity in m^3."""
    pts, cell = interior_points(spec)
    return float(pts.shape[0] * cell)


def build_pour_table(spec: ContainerSpec) -> PourTable:
    """Tabulate capacity and surface area per tilt; the spout is the body's +x side, tilting about y."""
    res = 0.0025
    pts, cell = interior_points(spec, res)
    th = np.radians(TILT_TABLE_DEG)
    lip = -spec.mouth_radius * np.sin(th) + spec.height * np.cos(th)
    caps, areas = [], []
    band = 2.0 * res
    floor_area = 0.5 * np.pi * spec.mouth_radius**2
    for t, lip_h in zip(th, lip):
        h = -pts[:, 0] * np.sin(t) + pts[:, 2] * np.cos(t)  # world-up height in the body frame
        caps.append(np.count_nonzero(h < lip_h) * cell)
        areas.append(max(np.count_nonzero((h < lip_h) & (h >= lip_h - band)) * cell / band, floor_area))
    return PourTable(np.asarray(caps), np.asarray(areas))
