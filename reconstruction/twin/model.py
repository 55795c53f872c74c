"""The digital twin P = {X_i}: typed components in the plant frame W (metres).

These types are what the planner builds collision objects from and what ``twin.json``
stores; they hold no simulator truth.  Components are ordered from the bottom of the main
stem to the top (``id`` 1..N in that order); ``labels`` maps every input point to one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CLASSES = ("leaf_top", "leaf_bottom", "side_stem", "main_stem", "pot", "soil")
LEAF_CLASSES = ("leaf_top", "leaf_bottom")
STEM_CLASSES = ("side_stem", "main_stem")


@dataclass
class SurfaceMesh:
    """A triangulated leaf surface: ``vertices`` (V, 3) m in W, ``faces`` (F, 3) int."""

    vertices: np.ndarray
    faces: np.ndarray

    def area(self) -> float:
        if len(self.faces) == 0:
            return 0.0
        t = self.vertices[self.faces]
        return float(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]),
                                          axis=1).sum())


@dataclass
class Polyline:
    """A stem's centre line, base to tip: ``points`` (M, 3) m in W, ``radius`` (M,) m."""

    points: np.ndarray
    radius: np.ndarray

    def length(self) -> float:
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())


@dataclass
class PotCylinder:
    """The pot as a (possibly tapered) cylinder on the z axis of W, bottom at z = 0."""

    radius_bottom: float
    radius_top: float
    height: float

    @property
    def radius(self) -> float:
        """The radius of the enclosing straight cylinder (for collision checks)."""
        return max(self.radius_bottom, self.radius_top)


@dataclass
class LeafShape:
    """β_i of a leaf.  ``length``/``width``/``area`` are from the method named in ``method``;
    the paper's baseline figures (oriented bounding box extents, ellipse area) ride along."""

    length: float  # m, along the surface from the blade base to the tip
    width: float  # m, widest extent across the midrib, along the surface
    area: float  # m², one side
    height: float  # m, centroid above the pot bottom (z of the centre in W)
    method: str  # "surface" (geodesic midrib, fitted surface) or "paper" (box and ellipse)
    length_obb: float = float("nan")
    width_obb: float = float("nan")
    area_ellipse: float = float("nan")


@dataclass
class Component:
    """One X_i = {x_i, q_i, c_i, β_i} plus the geometry a planner needs."""

    id: int  # 1..N, bottom of the main stem to the top of the plant
    cls: str  # one of CLASSES
    centre: np.ndarray  # x_i (3,), m in W
    direction: np.ndarray  # q_i (3,), unit; leaves: blade base → tip; stems: base → tip
    points: np.ndarray  # (n, 3) m in W, the input points assigned to it
    n_points: int
    shape: LeafShape | None = None  # leaves only
    normal: np.ndarray | None = None  # leaves: unit, the side facing up-ish (top side)
    base: np.ndarray | None = None  # leaves: blade base (attachment end); stems: base point
    mesh: SurfaceMesh | None = None  # leaves: fitted surface
    polyline: Polyline | None = None  # stems: centre line with radius
    cylinder: PotCylinder | None = None  # pot only
    parent: int | None = None  # id of the component it is attached to, if known
    score: float = 1.0  # classifier confidence in [0, 1]

    @property
    def is_leaf(self) -> bool:
        return self.cls in LEAF_CLASSES


@dataclass
class Twin:
    """The whole twin.  ``T_input_plant`` is the pose of W in the input's frame after unit
    scaling (metres); ``labels`` has one entry per input point (component id, −1 none)."""

    components: list[Component]
    labels: np.ndarray
    T_input_plant: np.ndarray
    frame_source: str  # "pot" (cylinder fit) or "stem_base" (no pot seen)
    units: str
    up: str
    input_path: str = ""
    input_kind: str = "points"  # "points" or "splats"
    detector: str = "ours"  # "ours" or "paper"
    notes: list[str] = field(default_factory=list)
    segments: np.ndarray | None = None  # per input point: raw segment key before detection

    def leaves(self) -> list[Component]:
        return [c for c in self.components if c.is_leaf]

    def stems(self) -> list[Component]:
        return [c for c in self.components if c.cls in STEM_CLASSES]

    def pot(self) -> Component | None:
        return next((c for c in self.components if c.cls == "pot"), None)

    def component(self, cid: int) -> Component:
        for c in self.components:
            if c.id == cid:
                return c
        raise KeyError(f"twin has no component {cid}")
