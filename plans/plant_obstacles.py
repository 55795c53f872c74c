"""The plant as the planner needs it: per-leaf surfaces, stems, the pot — in the plant frame.

Why a type of our own: the digital twin (reconstruction/twin/) is being built alongside; the
planner needs only this much of it; plans/twin_adapter.py fills it from a twin, and the
planning bench fills it from points sampled on simulated plants.  Frame: the plant frame W
(origin at the pot's bottom centre, z up), metres.

A leaf arrives as points on its surface (what a twin's Gaussians or a scan give) or as a
triangle mesh; :func:`leaf_surface_mesh` turns points into a surface mesh.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import Delaunay

from plans.errors import PlantModelError

MIN_LEAF_POINTS = 8


@dataclass
class LeafSurface:
    """One leaf: ``points`` (N, 3) on its surface, and/or a mesh ``vertices``/``faces``."""

    leaf_id: int
    points: np.ndarray | None = None
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None

    @property
    def name(self) -> str:
        return f"leaf-{self.leaf_id}"


@dataclass
class StemTube:
    """A stem (or petiole) as a polyline (M, 3) with one radius: a chain of solid capsules."""

    name: str
    polyline: np.ndarray
    radius: float


@dataclass
class PotCylinder:
    """The pot as a solid upright cylinder standing on the plant frame's origin."""

    radius: float
    height: float


@dataclass
class PlantObstacles:
    """Everything of the plant the arm must respect, plant frame W."""

    leaves: list[LeafSurface]
    stems: list[StemTube]
    pot: PotCylinder
    meta: dict = field(default_factory=dict)

    def leaf(self, leaf_id: int) -> LeafSurface:
        for lf in self.leaves:
            if lf.leaf_id == leaf_id:
                return lf
        raise KeyError(f"the plant model has no leaf {leaf_id}")

    def validate(self) -> None:
        """Refuse a model that cannot give obstacles (the planner would plan through it)."""
        if not (self.pot.radius > 0 and self.pot.height > 0):
            raise PlantModelError(f"pot cylinder needs positive radius and height, got "
                                  f"r={self.pot.radius}, h={self.pot.height}")
        for s in self.stems:
            p = np.asarray(s.polyline, dtype=np.float64)
            if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2 or not np.all(np.isfinite(p)):
                raise PlantModelError(f"stem {s.name!r}: needs a finite polyline of ≥ 2 points")
            if not s.radius > 0:
                raise PlantModelError(f"stem {s.name!r}: radius must be positive")
        for lf in self.leaves:
            has_mesh = lf.vertices is not None and lf.faces is not None and len(lf.faces) > 0
            n = 0 if lf.points is None else len(np.asarray(lf.points).reshape(-1, 3))
            if not has_mesh and n < MIN_LEAF_POINTS:
                raise PlantModelError(
                    f"{lf.name}: no surface mesh and {n} surface points (need a mesh or ≥ "
                    f"{MIN_LEAF_POINTS} points); the planner will not guess where the leaf is")


def leaf_surface_mesh(points: np.ndarray, max_edge: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """A surface mesh through points on one leaf: Delaunay over the leaf's best-fit plane.

    Why this works: a blade is close to a height field over its mean plane (the simulator's
    mechanics relies on the same), so a 2D triangulation of the projected points follows the
    surface.  Triangles with an edge longer than ``max_edge`` are dropped: they would span the
    far side of the hull.  Errors are on the safe side: a kept triangle that bridges a notch,
    or the two layers of a folded blade, only adds obstacle; a dropped one leaves a hole, so
    ``max_edge`` is generous (3 cm).
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(P) < MIN_LEAF_POINTS or not np.all(np.isfinite(P)):
        raise PlantModelError(f"a leaf mesh needs ≥ {MIN_LEAF_POINTS} finite points, got {len(P)}")
    c = P.mean(axis=0)
    _, s, Vt = np.linalg.svd(P - c, full_matrices=False)
    if s[1] < 1e-9:
        raise PlantModelError("leaf points are collinear; no surface through them")
    uv = (P - c) @ Vt[:2].T
    try:
        tri = Delaunay(uv).simplices
    except Exception as e:  # scipy's QhullError
        raise PlantModelError(f"cannot triangulate the leaf points: {e}") from None
    e = np.stack([np.linalg.norm(P[tri[:, i]] - P[tri[:, (i + 1) % 3]], axis=1)
                  for i in range(3)], axis=1)
    keep = e.max(axis=1) <= max_edge
    if not keep.any():
        keep = e.max(axis=1) <= np.percentile(e.max(axis=1), 50)
    return P, tri[keep].astype(np.int64)

