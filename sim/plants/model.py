"""The simulated plant and its ground truth.

A :class:`Plant` is a set of triangle-mesh :class:`Component` s in the plant frame W (origin at
the pot's bottom centre, z up, metres) plus a :class:`LeafTruth` per leaf.  Only ``sim/`` may
import this module: it *is* the ground truth the controller must never see.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class ComponentKind(str, enum.Enum):
    POT = "pot"
    SOIL = "soil"
    MAIN_STEM = "main_stem"
    SIDE_STEM = "side_stem"
    PETIOLE = "petiole"
    LEAF = "leaf"


@dataclass
class Mesh:
    """A triangle mesh; ``uv`` are per-vertex surface coordinates in metres (used by textures).

    For a leaf blade ``uv[:, 0]`` runs along the midrib from the blade base and ``uv[:, 1]``
    across it (signed, 0 on the midrib), both measured on the flattened blade.
    """

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64, counter-clockwise seen from the front (top) side
    uv: np.ndarray | None = None  # (V, 2) float64

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        if self.uv is not None:
            self.uv = np.asarray(self.uv, dtype=np.float64).reshape(-1, 2)
            if len(self.uv) != len(self.vertices):
                raise ValueError("uv needs one entry per vertex")
        if len(self.faces) and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise ValueError("face index out of range")

    def triangles(self) -> np.ndarray:
        return self.vertices[self.faces]

    def face_areas(self) -> np.ndarray:
        t = self.triangles()
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)

    def area(self) -> float:
        return float(self.face_areas().sum())

    def area_weighted_centroid(self) -> np.ndarray:
        a = self.face_areas()
        return (self.triangles().mean(axis=1) * a[:, None]).sum(0) / max(a.sum(), 1e-18)

    def transformed(self, T: np.ndarray) -> Mesh:
        """This mesh with its vertices mapped by the 4×4 rigid transform ``T``."""
        v = self.vertices @ T[:3, :3].T + T[:3, 3]
        return Mesh(v, self.faces.copy(), None if self.uv is None else self.uv.copy())

    @staticmethod
    def concatenate(meshes: list[Mesh]) -> Mesh:
        verts, faces, uvs, off = [], [], [], 0
        with_uv = all(m.uv is not None for m in meshes)
        for m in meshes:
            verts.append(m.vertices)
            faces.append(m.faces + off)
            if with_uv:
                uvs.append(m.uv)
            off += len(m.vertices)
        return Mesh(
            np.concatenate(verts) if verts else np.zeros((0, 3)),
            np.concatenate(faces) if faces else np.zeros((0, 3), np.int64),
            np.concatenate(uvs) if with_uv and uvs else None,
        )


@dataclass
class Material:
    """How a surface looks in the lightbox; colours are linear RGB in [0, 1].

    ``kind`` selects the shader: ``"leaf"`` (front/back colours, veins and variegation from
    ``uv``), ``"plain"`` (one colour with fine noise), ``"texture"`` (``texture`` image looked
    up with ``uv`` in [0, 1]²; used for markers).
    """

    kind: str = "plain"
    color: tuple[float, float, float] = (0.5, 0.5, 0.5)  # front / top side
    back_color: tuple[float, float, float] | None = None  # underside of a leaf
    vein_color: tuple[float, float, float] | None = None
    variegation_color: tuple[float, float, float] | None = None
    variegation: float = 0.0  # fraction of the blade variegated
    noise: float = 0.04  # amplitude of fine colour noise
    specular: float = 0.05
    texture: np.ndarray | None = None  # H×W (grey) or H×W×3, uint8
    pattern_seed: int = 0


@dataclass
class Component:
    """One part of the plant, its mesh in the plant frame W."""

    id: int  # unique in the plant, ≥ 1 (0 is "nothing" in id images)
    kind: ComponentKind
    name: str
    mesh: Mesh
    material: Material
    leaf_id: int | None = None  # for a leaf blade, itself; for a petiole, the leaf it carries


@dataclass
class LeafTruth:
    """What a ruler, a planimeter and a protractor would say about one leaf (plant frame W)."""

    leaf_id: int  # component id of the blade
    index: int  # 0 = lowest attachment, ordered bottom to top along the stem
    petiole_id: int | None  # component id of its petiole, if any
    attachment: np.ndarray  # petiole attachment on the stem: the hinge point
    hinge_axis: np.ndarray  # unit axis a lift rotates the leaf about (right-handed, lift = +)
    blade_base: np.ndarray  # where the midrib starts
    centroid: np.ndarray  # area-weighted centroid of the blade
    normal: np.ndarray  # unit, area-weighted mean normal of the top side
    principal_axis: np.ndarray  # unit, from the blade base toward the tip
    length: float  # along the midrib, metres
    width: float  # widest flattened extent across the midrib, metres
    area: float  # exact one-sided area of the blade mesh, m²
    height: float  # centroid height above the pot bottom, metres
    shape: str  # ovate, lanceolate, cordate, sagittate, elliptic
    break_angle: float = np.deg2rad(75.0)  # deflection about the hinge that breaks it
    stiffness: float = 0.02  # N·m/rad at the hinge


@dataclass
class PotSpec:
    radius_bottom: float
    radius_top: float
    height: float
    soil_depth: float  # soil surface this far below the rim


@dataclass
class MarkerSpec:
    """An ArUco marker glued to something: its id, side length and pose (z out of the face)."""

    dictionary: str  # cv2.aruco dictionary name, e.g. "DICT_4X4_50"
    marker_id: int
    size: float  # black-border side length, metres
    T_parent_marker: np.ndarray  # 4×4, the marker's centre and face in its parent's frame


@dataclass
class MarkerGroup:
    """ArUco tags glued to one rigid part (the tags around a pot): one render component."""

    markers: list[MarkerSpec]

    def __iter__(self):
        return iter(self.markers)

    def __len__(self) -> int:
        return len(self.markers)

    def by_id(self, marker_id: int) -> MarkerSpec:
        for m in self.markers:
            if m.marker_id == marker_id:
                return m
        raise KeyError(f"no tag with id {marker_id} in {[m.marker_id for m in self.markers]}")


@dataclass
class Plant:
    name: str
    species: str
    seed: int
    components: list[Component]
    leaves: list[LeafTruth]
    pot: PotSpec
    marker: MarkerGroup | None = None  # the plant's own tags, around the pot
    meta: dict = field(default_factory=dict)

    def component(self, cid: int) -> Component:
        for c in self.components:
            if c.id == cid:
                return c
        raise KeyError(f"plant {self.name!r} has no component {cid}")

    def leaf(self, leaf_id: int) -> LeafTruth:
        for lf in self.leaves:
            if lf.leaf_id == leaf_id:
                return lf
        raise KeyError(f"plant {self.name!r} has no leaf {leaf_id}")
