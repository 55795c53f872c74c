"""Contact geometry for the simulated arm: capsules (the links) against the station's things.

The arm's links are capsules (segment + radius, from the URDF collision cylinders); the world
offers named point clouds (leaves, with a contact radius per point), vertical cylinders (pots,
stem pieces) and axis-aligned boxes (table, turntable slab).  Everything is numpy and cheap
enough to run at the arm's 250 Hz control rate: each obstacle carries a bounding sphere, and
capsules that cannot reach it are skipped before any per-point work.

Distances are signed: negative means the capsule penetrates the obstacle by that much.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from drivers.interfaces import Contact

Capsule = tuple[str, np.ndarray, np.ndarray, float]
"""``(link_name, p0, p1, radius)``: a link's capsule, endpoints in world coordinates."""

_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


@dataclass
class PointCloudObstacle:
    """A named cloud (N×3, world) whose points count as spheres of ``radius``."""

    name: str
    points: np.ndarray
    radius: float = 0.0
    center: np.ndarray = field(init=False, repr=False)
    bound: float = field(init=False, repr=False)
    lo: np.ndarray = field(init=False, repr=False)
    hi: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self.points = np.ascontiguousarray(np.asarray(self.points, dtype=np.float64).reshape(-1, 3))
        if len(self.points) == 0:  # never touched
            self.center, self.bound = np.zeros(3), -np.inf
            self.lo, self.hi = np.full(3, np.inf), np.full(3, -np.inf)
            return
        lo, hi = self.points.min(axis=0), self.points.max(axis=0)
        self.center = (lo + hi) / 2
        self._sq = np.einsum("ij,ij->i", self.points, self.points)
        r2 = self._sq - 2 * self.points @ self.center + self.center @ self.center
        self.bound = float(np.sqrt(max(r2.max(), 0.0))) + self.radius
        self.lo, self.hi = lo - self.radius, hi + self.radius


@dataclass
class CylinderObstacle:
    """A solid vertical cylinder (axis along world z): a pot or a stem piece."""

    name: str
    center_xy: tuple[float, float]
    radius: float
    z_min: float
    z_max: float
    center: np.ndarray = field(init=False, repr=False)
    bound: float = field(init=False, repr=False)

    def __post_init__(self):
        if not (self.radius > 0 and self.z_max > self.z_min):
            raise ValueError(f"cylinder {self.name!r} needs radius > 0 and z_max > z_min")
        cx, cy = (float(v) for v in self.center_xy)
        self.center = np.array([cx, cy, (self.z_min + self.z_max) / 2])
        self.bound = float(np.hypot(self.radius, (self.z_max - self.z_min) / 2))
        self.lo = np.array([cx - self.radius, cy - self.radius, self.z_min])
        self.hi = np.array([cx + self.radius, cy + self.radius, self.z_max])

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Signed distance of points (..., 3) to the cylinder."""
        dr = np.hypot(p[..., 0] - self.center[0], p[..., 1] - self.center[1]) - self.radius
        dz = np.abs(p[..., 2] - self.center[2]) - (self.z_max - self.z_min) / 2
        outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
        return outside + np.minimum(np.maximum(dr, dz), 0.0)

    def closest(self, p: np.ndarray) -> np.ndarray:
        """The cylinder's point nearest ``p`` (``p`` itself when inside)."""
        v = p[:2] - self.center[:2]
        r = np.hypot(*v)
        xy = self.center[:2] + v * min(1.0, self.radius / r) if r > 0 else p[:2]
        return np.array([xy[0], xy[1], np.clip(p[2], self.z_min, self.z_max)])


@dataclass
class BoxObstacle:
    """A solid axis-aligned box ``lo``..``hi`` (world): the table, the turntable slab."""

    name: str
    lo: np.ndarray
    hi: np.ndarray
    center: np.ndarray = field(init=False, repr=False)
    bound: float = field(init=False, repr=False)

    def __post_init__(self):
        self.lo = np.asarray(self.lo, dtype=np.float64)
        self.hi = np.asarray(self.hi, dtype=np.float64)
        if self.lo.shape != (3,) or self.hi.shape != (3,) or np.any(self.hi <= self.lo):
            raise ValueError(f"box {self.name!r} needs 3-vectors lo < hi")
        self.center = (self.lo + self.hi) / 2
        self.bound = float(np.linalg.norm(self.hi - self.center))

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Signed distance of points (..., 3) to the box."""
        d = np.abs(p - self.center) - (self.hi - self.center)
        outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
        return outside + np.minimum(d.max(axis=-1), 0.0)

    def closest(self, p: np.ndarray) -> np.ndarray:
        return np.clip(p, self.lo, self.hi)


Obstacle = PointCloudObstacle | CylinderObstacle | BoxObstacle


# --------------------------------------------------------------------------------------
# Primitive distances
# --------------------------------------------------------------------------------------


def segment_point_distances(p0, p1, points) -> np.ndarray:
    """Unsigned distances (N,) from points (N, 3) to the segment p0–p1."""
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    d = p1 - p0
    w = pts - p0
    L2 = float(d @ d)
    t = np.clip(w @ d / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(pts))
    return np.linalg.norm(w - t[:, None] * d, axis=1)


def capsule_points_distance(p0, p1, radius: float, points, point_radius: float = 0.0):
    """Signed distance from a capsule to the nearest point of a cloud, and that point.

    Returns ``(min_distance, closest_point)``; ``(inf, None)`` for an empty cloud.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return np.inf, None
    dist = segment_point_distances(p0, p1, pts)
    i = int(np.argmin(dist))
    return float(dist[i] - radius - point_radius), pts[i].copy()


def _segments_to_centers(p0: np.ndarray, p1: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distances (M,) from one point ``c`` to M segments."""
    d = p1 - p0
    w = c - p0
    L2 = np.einsum("ij,ij->i", d, d)
    t = np.clip(np.einsum("ij,ij->i", w, d) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    return np.linalg.norm(w - t[:, None] * d, axis=1)


def _min_on_segments(sdf, p0: np.ndarray, p1: np.ndarray, iters: int = 20):
    """Minimise a convex signed distance along M segments at once: (values (M,), points (M,3)).

    A signed distance to a convex solid is convex along any line, so a coarse grid to bracket
    the minimum and a golden-section search inside the bracket find it.
    """
    d = p1 - p0
    grid = np.linspace(0.0, 1.0, 9)
    vals = sdf(p0[:, None, :] + grid[None, :, None] * d[:, None, :])
    k = np.argmin(vals, axis=1)
    a, b = grid[np.maximum(k - 1, 0)], grid[np.minimum(k + 1, len(grid) - 1)]
    for _ in range(iters):
        m1, m2 = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
        f1 = sdf(p0 + m1[:, None] * d)
        f2 = sdf(p0 + m2[:, None] * d)
        left = f1 < f2
        b = np.where(left, m2, b)
        a = np.where(left, a, m1)
    s = np.concatenate([(a + b)[:, None] / 2, grid[k][:, None]], axis=1)  # never worse than grid
    pts = p0[:, None, :] + s[:, :, None] * d[:, None, :]
    v = sdf(pts)
    j = np.argmin(v, axis=1)
    rows = np.arange(len(p0))
    return v[rows, j], pts[rows, j]


def _cloud_nearest(ob: PointCloudObstacle, p0: np.ndarray, p1: np.ndarray):
    """For K segments: index of the cloud's nearest point to each, and its distance.

    Written as N×K matrix products (no N×K×3 temporaries), which is what keeps a 2k-point
    leaf against every link under a millisecond.
    """
    P = ob.points
    d = p1 - p0
    L2 = np.einsum("kj,kj->k", d, d)
    wd = P @ d.T - np.einsum("kj,kj->k", p0, d)  # (N,K): (P - p0)·d
    t = np.clip(wd / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    w2 = ob._sq[:, None] - 2 * (P @ p0.T) + np.einsum("kj,kj->k", p0, p0)  # |P - p0|²
    dist2 = w2 - 2 * t * wd + t * t * L2
    j = np.argmin(dist2, axis=0)
    return j, np.sqrt(np.maximum(dist2[j, np.arange(len(p0))], 0.0))


def capsule_solid_distance(p0, p1, radius: float, solid: CylinderObstacle | BoxObstacle):
    """Signed distance from a capsule to a cylinder or box, and the solid's nearest point."""
    p0 = np.asarray(p0, dtype=np.float64).reshape(1, 3)
    p1 = np.asarray(p1, dtype=np.float64).reshape(1, 3)
    v, pts = _min_on_segments(solid.sdf, p0, p1)
    return float(v[0] - radius), solid.closest(pts[0])


# --------------------------------------------------------------------------------------
# Contacts
# --------------------------------------------------------------------------------------


def capsule_contacts(capsules: list[Capsule], obstacles: list[Obstacle]) -> list[Contact]:
    """Every (link, obstacle) pair that touches, deepest first; one Contact per pair.

    ``depth`` is the penetration in metres; ``point`` the obstacle's point nearest the link.
    """
    if not capsules or not obstacles:
        return []
    names = [c[0] for c in capsules]
    p0 = np.array([c[1] for c in capsules], dtype=np.float64).reshape(-1, 3)
    p1 = np.array([c[2] for c in capsules], dtype=np.float64).reshape(-1, 3)
    rad = np.array([c[3] for c in capsules], dtype=np.float64)
    best: dict[tuple[str, str], Contact] = {}

    def add(i: int, obj: str, dist: float, point) -> None:
        key = (names[i], obj)
        if dist < 0 and (key not in best or -dist > best[key].depth):
            best[key] = Contact(names[i], obj, float(-dist), tuple(float(x) for x in point))

    cap_lo = np.minimum(p0, p1) - rad[:, None]
    cap_hi = np.maximum(p0, p1) + rad[:, None]
    for ob in obstacles:
        # early-outs: bounding boxes must overlap and the bounding sphere must be in reach
        near = np.all((cap_lo <= ob.hi) & (cap_hi >= ob.lo), axis=1)
        idx = np.flatnonzero(near)
        if len(idx) == 0:
            continue
        idx = idx[_segments_to_centers(p0[idx], p1[idx], ob.center) - rad[idx] - ob.bound < 0]
        if len(idx) == 0:
            continue
        if isinstance(ob, PointCloudObstacle):
            j, dmin = _cloud_nearest(ob, p0[idx], p1[idx])
            dmin = dmin - rad[idx] - ob.radius
            for k, i in enumerate(idx):
                add(int(i), ob.name, float(dmin[k]), ob.points[j[k]])
        else:
            v, pts = _min_on_segments(ob.sdf, p0[idx], p1[idx])
            for k, i in enumerate(idx):
                dist = float(v[k] - rad[i])
                if dist < 0:
                    add(int(i), ob.name, dist, ob.closest(pts[k]))
    return sorted(best.values(), key=lambda c: -c.depth)
