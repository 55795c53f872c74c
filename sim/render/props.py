"""Static station geometry as render parts: the turntable with its marker ring, the lightbox.

Frames: the turntable parts are given in the TURNTABLE frame (origin at the top centre, z up,
metres; it turns with the table) and the caller places them with ``place_parts(parts,
T_world_turntable)``.  The lightbox is given in the station frame S (same origin at angle 0).

Turntable markers: marker k of n sits at angle θ_k = 2πk/n (counter-clockwise from the
turntable's +x, seen from above), centre at ``radius`` from the axis, 0.5 mm above the top,
face up (marker z = turntable z), marker y (the printed image's top edge) pointing radially
outward, so marker x = y × z points clockwise (−θ̂).  Marker k has id k and component id
``TURNTABLE_MARKER_BASE + k``.
"""

from __future__ import annotations

import numpy as np

from sim import ids
from sim.plants.model import MarkerSpec, Material, Mesh
from sim.render.camera import validate_pose
from sim.render.markers import marker_part

Part = tuple[Mesh, int, Material]

MARKER_LIFT = 0.0005  # m above the table top: no z-fighting with the disc


def place_parts(parts: list[Part], T: np.ndarray) -> list[Part]:
    """``parts`` with every mesh mapped by the rigid 4×4 ``T`` (e.g. T_world_turntable)."""
    T = validate_pose(T, "T")
    return [(mesh.transformed(T), cid, mat) for mesh, cid, mat in parts]


def turntable_marker_specs(n: int = 8, dictionary: str = "DICT_4X4_50", size: float = 0.055,
                           radius: float = 0.16, first_id: int = 0) -> list[MarkerSpec]:
    """The marker ring on the turntable top, ``T_parent_marker`` = T_turntable_marker."""
    specs = []
    for k in range(n):
        th = 2 * np.pi * k / n
        y = np.array([np.cos(th), np.sin(th), 0.0])  # radially outward
        z = np.array([0.0, 0.0, 1.0])
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2] = np.cross(y, z), y, z
        T[:3, 3] = radius * y + MARKER_LIFT * z
        specs.append(MarkerSpec(dictionary, first_id + k, size, T))
    return specs


def _disc(radius: float, thickness: float, segments: int) -> Mesh:
    """A closed cylinder, top face at z = 0, outward (CCW) winding, uv in metres."""
    th = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(th), radius * np.sin(th)], 1)
    i = np.arange(segments)
    j = (i + 1) % segments
    top = np.concatenate([[[0.0, 0.0, 0.0]], np.c_[ring, np.zeros(segments)]])
    bot = top - [0.0, 0.0, thickness]
    # top fan (vertices 0..S), bottom fan (S+1..2S+1), side wall (own vertices, seam-free uv)
    side_top = np.c_[ring, np.zeros(segments)]
    side_bot = side_top - [0.0, 0.0, thickness]
    verts = np.concatenate([top, bot, side_top, side_top[:1], side_bot, side_bot[:1]])
    o_b, o_st, o_sb = segments + 1, 2 * segments + 2, 3 * segments + 3
    k = np.arange(segments)
    faces = np.concatenate([
        np.c_[np.zeros(segments, int), i + 1, j + 1],
        np.c_[np.full(segments, o_b), o_b + j + 1, o_b + i + 1],
        np.c_[o_sb + k, o_sb + k + 1, o_st + k + 1],
        np.c_[o_sb + k, o_st + k + 1, o_st + k],
    ])
    arc = np.r_[th, 2 * np.pi] * radius
    uv = np.concatenate([top[:, :2], bot[:, :2] * [1, -1], np.c_[arc, np.zeros(segments + 1)],
                         np.c_[arc, np.full(segments + 1, -thickness)]])
    return Mesh(verts, faces, uv)


def turntable_parts(radius: float = 0.22, thickness: float = 0.03,
                    markers: list[MarkerSpec] | None = None, segments: int = 128) -> list[Part]:
    """The turntable disc (mid-grey matte, id TURNTABLE) and its markers, TURNTABLE frame.

    ``markers`` defaults to ``turntable_marker_specs()``; pass ``[]`` for a bare disc.
    """
    if not (radius > 0 and thickness > 0):
        raise ValueError("turntable radius and thickness must be positive")
    grey = Material(kind="plain", color=(0.18, 0.18, 0.18), noise=0.05, specular=0.02,
                    pattern_seed=ids.TURNTABLE)
    parts: list[Part] = [(_disc(radius, thickness, segments), ids.TURNTABLE, grey)]
    for k, spec in enumerate(turntable_marker_specs() if markers is None else markers):
        cid = ids.TURNTABLE_MARKER_BASE + k
        mesh, mat = marker_part(spec, np.eye(4), cid)
        parts.append((mesh, cid, mat))
    return parts


def _quad(c, e1, e2) -> Mesh:
    """A rectangle c + a·e1 + b·e2, front (CCW) face toward e1 × e2, uv in metres."""
    c, e1, e2 = (np.asarray(a, float) for a in (c, e1, e2))
    l1, l2 = np.linalg.norm(e1), np.linalg.norm(e2)
    return Mesh([c, c + e1, c + e1 + e2, c + e2], [[0, 1, 2], [0, 2, 3]],
                [[0, 0], [l1, 0], [l1, l2], [0, l2]])


def lightbox_parts(size: float = 1.0, floor_z: float = -0.03) -> list[Part]:
    """An open-fronted white box in the station frame S (id LIGHTBOX), faces toward inside.

    Floor at ``floor_z`` (under the turntable), x and y in ±size/2, ceiling ``size`` above the
    floor; back (+y) and side walls closed, the −y side open toward the cameras (y ≈ −0.6).
    """
    if not size > 0:
        raise ValueError("lightbox size must be positive")
    h, s, f = size / 2, size, floor_z
    walls = [
        _quad((-h, -h, f), (s, 0, 0), (0, s, 0)),  # floor, faces +z
        _quad((-h, h, f), (s, 0, 0), (0, 0, s)),  # back wall, faces −y
        _quad((-h, -h, f), (0, s, 0), (0, 0, s)),  # left wall (−x), faces +x
        _quad((h, -h, f), (0, 0, s), (0, s, 0)),  # right wall (+x), faces −x
        _quad((-h, -h, f + s), (0, s, 0), (s, 0, 0)),  # ceiling, faces −z
    ]
    white = Material(kind="plain", color=(0.95, 0.95, 0.93), noise=0.015, specular=0.0,
                     pattern_seed=ids.LIGHTBOX)
    return [(Mesh.concatenate(walls), ids.LIGHTBOX, white)]
