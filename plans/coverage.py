"""View coverage predicted from the twin (paper eq. view coverage, issue 7 part 3).

C(π, X_i) = visible hidden-side area / leaf one-side area.  The twin's leaf is turned rigidly
about its hinge by the planned motion (:class:`LeafMotion`), then the inspection camera's rays
are cast (Embree) against every twin component — leaves (neighbours the tool or the moving leaf
will push moved too), stems as tubes along their centre lines, the pot cylinder — and the tool.
Area-weighted: the leaf's faces are sampled about every 1.5–3 mm and each sample counts with its
share of the area if it shows its hidden side to the camera, lies in the image and no ray hits
anything before it.  The per-pixel masks the closed loop needs come from a second cast, one ray
per pixel around the leaf, so they are a real rendering of the prediction.

Frames: plant frame W (the twin's); ``T_cam_plant`` is the plant in the OpenCV camera frame.
"""

from __future__ import annotations

import functools
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from drivers.interfaces import CameraIntrinsics
from plans.plant_obstacles import leaf_surface_mesh

SIDES = ("underside", "top")
TOOL_MARGIN_PX = 112  # LeafWithoutTool's tool depth reaches this far round the leaf: the
# measurement moves it up to ~90 px for the hinge's error and 15 px for the registration's
TOOL_ID = -1  # occluder id of the tool (and anything else passed in tool_parts_W)
PETIOLE_REACH = 0.02  # m: a stem chain ending this close to a blade base is its petiole
SELF_TOL = 1.5e-3  # m: a hit this close before a sample is the sample's own surface
MIN_COS = 0.05  # grazing limit for a pixel's surface area (1/cos blows up at the silhouette)
TUBE_SIDES = 8
POT_SEGMENTS = 48


# ----------------------------------------------------------------------------------------
# Leaf motion
# ----------------------------------------------------------------------------------------


def _unit(v, what: str = "vector") -> np.ndarray:
    v = np.asarray(v, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"{what} has no direction (norm {n:.3g})")
    return v / n


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """3×3 right-handed rotation by ``angle`` about unit ``axis`` (cv2.Rodrigues)."""
    R, _ = cv2.Rodrigues(np.asarray(axis, np.float64).reshape(3, 1) * float(angle))
    return R


@dataclass
class LeafMotion:
    """Rigid rotation of one leaf about its hinge, plant frame W."""

    hinge: np.ndarray  # (3,) point on the hinge axis
    axis: np.ndarray  # (3,) unit
    angle: float  # rad, right-handed about axis

    def __post_init__(self):
        self.hinge = np.asarray(self.hinge, dtype=np.float64).reshape(3)
        self.axis = _unit(self.axis, "hinge axis")
        self.angle = float(self.angle)
        if not (np.all(np.isfinite(self.hinge)) and np.isfinite(self.angle)):
            raise ValueError("leaf motion needs a finite hinge point and angle")

    def transform(self) -> np.ndarray:
        """4×4 in W: x ↦ R (x − hinge) + hinge."""
        T = np.eye(4)
        T[:3, :3] = R = rotation_about(self.axis, self.angle)
        T[:3, 3] = self.hinge - R @ self.hinge
        return T

    def to_json(self) -> dict:
        return {"hinge": self.hinge.tolist(), "axis": self.axis.tolist(), "angle": self.angle}

    @classmethod
    def from_json(cls, d: dict) -> LeafMotion:
        return cls(np.asarray(d["hinge"]), np.asarray(d["axis"]), float(d["angle"]))


def leaf_hinge(twin, leaf) -> np.ndarray:
    """Where the leaf turns: the start of its petiole when the twin has one (a stem chain that
    is the leaf's parent and ends at the blade base), else the blade base itself."""
    if leaf.base is None:
        raise ValueError(f"twin leaf {leaf.id} has no blade base: its hinge is unknown")
    base = np.asarray(leaf.base, np.float64)
    if leaf.parent is not None:
        try:
            par = twin.component(leaf.parent)
        except KeyError:
            par = None
        if par is not None and par.cls == "side_stem" and par.polyline is not None \
                and len(par.polyline.points) >= 2:
            P = np.asarray(par.polyline.points, np.float64)
            if np.linalg.norm(P[-1] - base) <= PETIOLE_REACH:
                return P[0].copy()
    return base.copy()


def leaf_motion_from_tool(leaf, contact_start_W, contact_end_W, *,
                          hinge: np.ndarray | None = None) -> LeafMotion:
    """The leaf turned about its hinge so the point under the ring follows the ring.

    ``leaf`` is the twin Component; ``hinge`` defaults to its blade base (pass
    :func:`leaf_hinge` for the petiole's start).  The axis is perpendicular to the hinge →
    contact direction and to the tool's travel; the angle is the one that turns the contact's
    direction from the hinge onto the ring's end position (the blade passes through the ring).
    """
    h = np.asarray(leaf.base if hinge is None else hinge, dtype=np.float64)
    if h is None or h.shape != (3,):
        raise ValueError(f"twin leaf {getattr(leaf, 'id', '?')} has no hinge point")
    s = np.asarray(contact_start_W, np.float64).reshape(3) - h
    e = np.asarray(contact_end_W, np.float64).reshape(3) - h
    travel = e - s
    if np.linalg.norm(s) < 1e-6:
        raise ValueError("the contact point lies on the hinge: the tool cannot turn the leaf")
    if np.linalg.norm(travel) < 1e-9:
        axis = _fallback_axis(leaf, s)
        return LeafMotion(h, axis, 0.0)
    axis = np.cross(s, travel)
    if np.linalg.norm(axis) < 1e-9 * np.linalg.norm(s) * np.linalg.norm(travel):
        axis = _fallback_axis(leaf, s)  # travel along the leaf: it cannot turn the leaf
    axis = _unit(axis, "hinge axis")
    sp, ep = s - axis * (s @ axis), e - axis * (e @ axis)
    angle = float(np.arctan2(axis @ np.cross(sp, ep), sp @ ep))
    return LeafMotion(h, axis, angle)


def _fallback_axis(leaf, s: np.ndarray) -> np.ndarray:
    """Horizontal and across the leaf (what a vertical lift turns it about)."""
    a = np.cross(s, [0.0, 0.0, 1.0])
    if np.linalg.norm(a) < 1e-9 and getattr(leaf, "normal", None) is not None:
        a = np.cross(s, leaf.normal)
    if np.linalg.norm(a) < 1e-9:
        a = np.array([1.0, 0.0, 0.0])
    return _unit(a)


def lift_axis(twin, leaf) -> tuple[np.ndarray, np.ndarray]:
    """Hinge point and the horizontal axis about which a positive turn raises the leaf's tip."""
    h = leaf_hinge(twin, leaf)
    d = np.asarray(leaf.centre, np.float64) - h
    dh = np.array([d[0], d[1], 0.0])
    if np.linalg.norm(dh) < 1e-6:
        dh = np.array([*np.asarray(leaf.direction, np.float64)[:2], 0.0])
    if np.linalg.norm(dh) < 1e-9:
        dh = np.array([1.0, 0.0, 0.0])
    return h, _unit(np.cross(dh, [0.0, 0.0, 1.0]))


def pushed_leaves(twin, leaf_id: int, motion: LeafMotion, *, steps: int = 12,
                  clearance: float = 0.001, samples: int = 200,
                  tool_sweep_W: list | None = None) -> dict[int, LeafMotion]:
    """Neighbours the moving leaf will push, and how far (for ``predict_coverage(moved=)``).

    Each other leaf turns about its own hinge (horizontal, across it) just enough that no
    point of the moving blade, swept through the motion in ``steps``, passes through it: a
    point keeps the side of the neighbour's surface it was on when it first came over the
    neighbour's outline.  ``tool_sweep_W``: the tool's surface points (n, 3) at successive
    poses along the motion (:func:`ring_tool_points`), so leaves the tool itself reaches are
    pushed too.  One level only: a pushed leaf pushing a third is not followed.
    """
    geo = _twin_geometry(twin)
    if leaf_id not in geo.meshes:
        raise ValueError(f"twin leaf {leaf_id} has no surface")
    V0, _ = geo.meshes[leaf_id]
    pick = np.linspace(0, len(V0) - 1, min(samples, len(V0))).astype(int)
    P0 = V0[pick]
    sweep = [_transformed(P0, LeafMotion(motion.hinge, motion.axis,
                                         motion.angle * k / steps).transform())
             for k in range(steps + 1)]
    if tool_sweep_W:
        idx = np.rint(np.linspace(0, len(tool_sweep_W) - 1, steps + 1)).astype(int)
        sweep = [np.vstack([P, np.asarray(tool_sweep_W[i], np.float64).reshape(-1, 3)])
                 for P, i in zip(sweep, idx, strict=True)]
    allp = np.concatenate(sweep)
    lo, hi = allp.min(0), allp.max(0)
    out = {}
    for cid in sorted(geo.leaf_ids - {leaf_id}):
        Vj, _ = geo.meshes[cid]
        if np.any(Vj.max(0) < lo - 0.01) or np.any(Vj.min(0) > hi + 0.01):
            continue
        leaf = twin.component(cid)
        try:
            h, a = lift_axis(twin, leaf)
        except ValueError:
            continue
        d = _push_angle(Vj, leaf.normal, h, a, sweep, clearance)
        if abs(d) > 1e-4:
            out[cid] = LeafMotion(h, a, d)
    return out


def _push_angle(Vj, normal, h, a, sweep, clearance) -> float:
    """The turn of a neighbour (vertices ``Vj``, hinge ``h``, axis ``a``) that keeps the swept
    points each on their side of it, found step by step (bisection on the turn)."""
    if normal is None:
        return 0.0
    from scipy.spatial import cKDTree

    w = _unit(normal)
    u = _unit(np.cross(a, w)) if np.linalg.norm(np.cross(a, w)) > 1e-6 else _unit(
        np.cross([1.0, 0, 0], w))
    F = np.stack([u, np.cross(w, u), w], 1)  # neighbour frame: (u, v) across, w its normal
    q = (Vj - h) @ F
    tree = cKDTree(q[:, :2])
    reach = float(np.median(tree.query(q[:, :2], k=2)[0][:, 1]))

    def signed(P, d):
        R = rotation_about(a, -d)  # the points turned back into the neighbour's rest frame
        x = ((P - h) @ R.T) @ F
        dist, j = tree.query(x[:, :2])
        return dist <= reach, x[:, 2] - q[j, 2]

    side = np.zeros(len(sweep[0]))
    d = 0.0
    for P in sweep:
        inside, g = signed(P, d)
        new = inside & (side == 0) & (np.abs(g) > clearance)
        side[new] = np.sign(g[new])
        bad = inside & (side != 0) & (side * g < clearance)
        if not bad.any():
            continue
        up = float(np.sign(side[bad].mean()) * -1.0)  # points from below push the leaf up
        lo_, hi_ = d, d + up * np.radians(90.0)
        for _ in range(16):
            mid = 0.5 * (lo_ + hi_)
            ins, gm = signed(P, mid)
            if np.any(ins & (side != 0) & (side * gm < clearance) & bad):
                lo_ = mid
            else:
                hi_ = mid
        d = hi_
    return float(d)


# ----------------------------------------------------------------------------------------
# Occluder geometry from the twin
# ----------------------------------------------------------------------------------------


def tube_mesh(points: np.ndarray, radius, sides: int = TUBE_SIDES) -> tuple[np.ndarray, np.ndarray]:
    """Closed tube (vertices, faces) around a polyline with per-point (or one) radius."""
    c = np.asarray(points, np.float64).reshape(-1, 3)
    keep = np.r_[True, np.linalg.norm(np.diff(c, axis=0), axis=1) > 1e-9]
    r = np.broadcast_to(np.asarray(radius, np.float64), (len(c),))[keep]
    c = c[keep]
    if len(c) < 2:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    t = np.gradient(c, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ref = np.array([1.0, 0, 0]) if abs(t[0, 0]) < 0.9 else np.array([0, 1.0, 0])
    n = np.empty_like(t)
    prev = np.cross(t[0], ref)
    for i in range(len(c)):  # parallel transport: no twist along the tube
        v = prev - (prev @ t[i]) * t[i]
        prev = n[i] = v / np.linalg.norm(v)
    b = np.cross(t, n)
    th = 2 * np.pi * np.arange(sides) / sides
    ring = np.cos(th)[None, :, None] * n[:, None] + np.sin(th)[None, :, None] * b[:, None]
    V = (c[:, None] + r[:, None, None] * ring).reshape(-1, 3)
    i, k = np.meshgrid(np.arange(len(c) - 1), np.arange(sides), indexing="ij")
    a0, a1 = i * sides + k, i * sides + (k + 1) % sides
    b0, b1 = a0 + sides, a1 + sides
    F = [np.stack([a0, a1, b1], -1).reshape(-1, 3), np.stack([a0, b1, b0], -1).reshape(-1, 3)]
    nv = len(V)
    V = np.vstack([V, c[:1], c[-1:]])
    kk = np.arange(sides)
    last = (len(c) - 1) * sides
    F += [np.stack([np.full(sides, nv), (kk + 1) % sides, kk], 1),
          np.stack([np.full(sides, nv + 1), last + kk, last + (kk + 1) % sides], 1)]
    return V, np.concatenate(F).astype(np.int64)


def capsule_mesh(a, b, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """A capsule as a closed tube extended by its radius at both ends (for occlusion only)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = b - a
    L = float(np.linalg.norm(d))
    if L < 1e-9:
        d, L = np.array([1.0, 0, 0]), 0.0
    u = d / max(L, 1e-12)
    return tube_mesh(np.stack([a - radius * u, b + radius * u]), radius)


def pot_mesh(radius_bottom: float, radius_top: float, height: float,
             segments: int = POT_SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """The pot as a closed tapered cylinder on the z axis, bottom at z = 0 (soil fills it)."""
    th = 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], 1)
    bot = ring * radius_bottom
    top = ring * radius_top + [0, 0, height]
    V = np.vstack([bot, top, [[0, 0, 0], [0, 0, height]]])
    k = np.arange(segments)
    k1 = (k + 1) % segments
    F = np.concatenate([np.stack([k, k1, segments + k1], 1), np.stack([k, segments + k1,
                                                                          segments + k], 1),
                        np.stack([np.full(segments, 2 * segments), k1, k], 1),
                        np.stack([np.full(segments, 2 * segments + 1), segments + k,
                                  segments + k1], 1)])
    return V, F.astype(np.int64)


def leaf_mesh(leaf) -> tuple[np.ndarray, np.ndarray]:
    """The leaf's fitted surface (or one meshed from its points)."""
    m = leaf.mesh
    if m is not None and len(m.faces):
        return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    if leaf.points is None or len(leaf.points) < 8:
        raise ValueError(f"twin leaf {leaf.id} has neither a surface mesh nor enough points")
    return leaf_surface_mesh(leaf.points)


@dataclass
class _TwinGeometry:
    """Every twin component as triangles, plant frame, built once per twin."""

    meshes: dict[int, tuple[np.ndarray, np.ndarray]]  # id → (V, F)
    leaf_ids: set


_GEOMETRY: dict[int, tuple[weakref.ref, _TwinGeometry]] = {}


def _twin_geometry(twin) -> _TwinGeometry:
    hit = _GEOMETRY.get(id(twin))
    if hit is not None and hit[0]() is twin:
        return hit[1]
    meshes, leaves = {}, set()
    for c in twin.components:
        if c.is_leaf:
            try:
                meshes[c.id] = leaf_mesh(c)
            except Exception:  # noqa: BLE001 - a leaf with no surface hides nothing we know of
                continue
            leaves.add(c.id)
        elif c.polyline is not None and len(c.polyline.points) >= 2:
            meshes[c.id] = tube_mesh(c.polyline.points, np.maximum(c.polyline.radius, 1e-3))
        elif c.cylinder is not None:
            cy = c.cylinder
            meshes[c.id] = pot_mesh(cy.radius_bottom, cy.radius_top, cy.height)
    geo = _TwinGeometry(meshes, leaves)
    for k in [k for k, (ref, _) in _GEOMETRY.items() if ref() is None]:
        del _GEOMETRY[k]
    _GEOMETRY[id(twin)] = (weakref.ref(twin), geo)
    return geo


def _transformed(V: np.ndarray, T: np.ndarray | None) -> np.ndarray:
    return V if T is None else V @ T[:3, :3].T + T[:3, 3]


def _tool_meshes(parts) -> list[tuple[np.ndarray, np.ndarray]]:
    """Tool parts: capsules ``(a, b, radius)`` / ``(name, a, b, radius)``, ``(V, F)`` pairs,
    or mesh objects with ``vertices`` and ``faces`` (SurfaceMesh, trimesh) — all in W."""
    out = []
    for k, p in enumerate(parts or []):
        if hasattr(p, "vertices") and hasattr(p, "faces"):
            out.append((np.asarray(p.vertices, np.float64), np.asarray(p.faces, np.int64)))
        elif isinstance(p, tuple | list) and len(p) == 4:
            out.append(capsule_mesh(p[1], p[2], float(p[3])))
        elif isinstance(p, tuple | list) and len(p) == 3 and np.ndim(p[2]) == 0:
            out.append(capsule_mesh(p[0], p[1], float(p[2])))
        elif isinstance(p, tuple | list) and len(p) == 2:
            out.append((np.asarray(p[0], np.float64), np.asarray(p[1], np.int64)))
        else:
            raise ValueError(f"tool part {k}: expected a capsule (a, b, r), (name, a, b, r), "
                             f"(vertices, faces) or a mesh, got {type(p).__name__}")
    return out


class _Scene:
    """One Embree BVH over triangles with a component id per triangle."""

    def __init__(self, parts: list[tuple[int, np.ndarray, np.ndarray]]):
        Vs, Fs, ids, n = [], [], [], 0
        for cid, V, F in parts:
            if not len(F):
                continue
            Vs.append(V)
            Fs.append(F + n)
            ids.append(np.full(len(F), cid, np.int64))
            n += len(V)
        self.V = np.concatenate(Vs) if Vs else np.zeros((0, 3))
        self.F = np.concatenate(Fs) if Fs else np.zeros((0, 3), np.int64)
        self.tri_id = np.concatenate(ids) if ids else np.zeros(0, np.int64)
        self._scene = None
        if len(self.F):
            self._scene = rtcs.EmbreeScene()
            self._mesh = TriangleMesh(self._scene, np.ascontiguousarray(self.V, np.float32),
                                      np.ascontiguousarray(self.F, np.int32))

    def cast(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """First hit per ray: (triangle index or −1, distance or inf)."""
        n = len(dirs)
        if self._scene is None or n == 0:
            return np.full(n, -1, np.int64), np.full(n, np.inf)
        o = np.ascontiguousarray(np.broadcast_to(np.asarray(origin, np.float32), (n, 3)))
        r = self._scene.run(o, np.ascontiguousarray(dirs, np.float32), None, "INTERSECT", 1)
        prim = np.where(r["geomID"] >= 0, r["primID"], -1).astype(np.int64)
        return prim, np.where(prim >= 0, r["tfar"], np.inf).astype(np.float64)


# ----------------------------------------------------------------------------------------
# Camera
# ----------------------------------------------------------------------------------------


def _dist_key(intr: CameraIntrinsics) -> tuple:
    return (int(intr.width), int(intr.height), float(intr.fx), float(intr.fy), float(intr.cx),
            float(intr.cy), tuple(float(c) for c in intr.dist))


@functools.lru_cache(maxsize=4)
def _lens(key: tuple):
    """Per-pixel unit rays (H, W, 3) in the camera frame, their solid angles (H, W), and the
    largest undistorted radius where the distortion model is still one-to-one."""
    w, h, fx, fy, cx, cy, dist = key
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 40, 1e-10)
    xy = cv2.undistortPoints(pts, K, np.asarray(dist), criteria=crit).reshape(-1, 2)
    d = np.concatenate([xy, np.ones((len(xy), 1))], 1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rays = d.reshape(h, w, 3)
    du = np.gradient(rays, axis=1)
    dv = np.gradient(rays, axis=0)
    omega = np.linalg.norm(np.cross(du, dv), axis=2)
    k1, k2, _, _, k3 = dist
    r = np.linspace(0, 4, 4001)
    slope = 1 + 3 * k1 * r**2 + 5 * k2 * r**4 + 7 * k3 * r**6  # d(r·radial)/dr
    bad = np.nonzero(slope <= 0)[0]
    r_max = float(r[bad[0]]) if len(bad) else np.inf
    return rays.astype(np.float32), omega, r_max


def _project(P_cam: np.ndarray, intr: CameraIntrinsics
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixels (N, 2) of camera-frame points, whether each projects at all (in front, inside
    the lens model's one-to-one range) and whether it lands in the image."""
    _, _, r_max = _lens(_dist_key(intr))
    z = P_cam[:, 2]
    ok = z > 1e-3
    zz = np.where(ok, z, 1.0)
    r = np.hypot(P_cam[:, 0] / zz, P_cam[:, 1] / zz)
    ok &= r < r_max
    uv = np.full((len(P_cam), 2), -1.0)
    if ok.any():
        p, _ = cv2.projectPoints(P_cam[ok].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intr.K,
                                 intr.dist_coeffs)
        uv[ok] = p.reshape(-1, 2)
    inside = ok & (uv[:, 0] >= -0.5) & (uv[:, 0] < intr.width - 0.5) \
        & (uv[:, 1] >= -0.5) & (uv[:, 1] < intr.height - 0.5)
    return uv, ok, inside


def _check_pose(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)) or not np.allclose(
            T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-6):
        raise ValueError("T_cam_plant must be a finite rigid 4×4 transform")
    return T


# ----------------------------------------------------------------------------------------
# Prediction
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LeafWithoutTool:
    """The target leaf rendered as if the tool were not there (every other occluder kept),
    each pixel with its depth, and the tool's depth per pixel over the leaf's image box widened
    by ``TOOL_MARGIN_PX``: what the measurement needs to move the leaf in the image (by the
    hinge's error) and let the tool, which the arm placed and which does not move with it,
    hide what lands behind it."""

    leaf_mask: np.ndarray  # (H, W) bool
    visible_mask: np.ndarray  # (H, W) bool, its hidden side
    leaf_pixel_area: np.ndarray  # (H, W) m² of leaf surface per pixel
    depth: np.ndarray  # (H, W) m along the ray to the leaf, inf elsewhere
    tool_depth: np.ndarray  # (H, W) m along the ray to the tool, inf elsewhere


@dataclass
class CoveragePrediction:
    """What the twin says the inspection camera will see of the leaf's hidden side."""

    coverage: float  # predicted C
    side: str  # "underside" | "top"
    leaf_area: float  # m² (one side, twin mesh)
    visible_mask: np.ndarray  # (H, W) bool, pixels where the hidden side is predicted visible
    leaf_mask: np.ndarray  # (H, W) bool, pixels of the target leaf (either side)
    pixel_area: np.ndarray  # (H, W) float, m² of hidden-side surface per pixel (0 elsewhere)
    occluders: dict[int, float]  # component id → fraction of hidden side it hides
    leaf_id: int = 0
    facing: float = 0.0  # fraction of the leaf whose hidden side faces the camera
    in_image: float = 0.0  # fraction of the leaf inside the image
    rest_leaf_mask: np.ndarray | None = None  # (H, W) bool, the leaf at rest (before image)
    rest_visible_mask: np.ndarray | None = None  # (H, W) bool, its hidden side seen at rest
    rest_coverage: float = float("nan")  # C with the leaf at rest (masks=True only)
    leaf_pixel_area: np.ndarray | None = None  # (H, W) m² per pixel of either side, leaf only
    change_mask: np.ndarray | None = None  # (H, W) bool, pixels the motion changes (any part)
    # (H, W) bool, pixels where the tool is the first thing seen (masks=True with tool parts):
    # the measurement must not take the tool's arrival for the leaf's change
    tool_mask: np.ndarray | None = None
    px_per_m: float = float("nan")  # image scale at the leaf: f / its depth (masks=True)
    # the moved leaf without the tool, with depths (masks=True with a motion and tool parts):
    # the measurement moves the leaf by the hinge's error, and what the tool hid of the twin's
    # leaf where the twin put it is no guide to what it hides where the leaf lands
    untooled: LeafWithoutTool | None = None
    motion: LeafMotion | None = None
    notes: list[str] = field(default_factory=list)
    # the same prediction for the leaf turned by another angle about the same hinge, or about
    # another point on the same axis (masks on, no rest pass): what the closed loop fits to the
    # image; None where it cannot be redone
    repredict: Callable[..., CoveragePrediction] | None = field(default=None, repr=False)

    def summary(self) -> dict:
        """JSON-ready figures (no masks)."""
        return {"leaf_id": self.leaf_id, "side": self.side, "coverage": round(self.coverage, 4),
                "leaf_area_m2": self.leaf_area, "facing": round(self.facing, 4),
                "in_image": round(self.in_image, 4),
                "occluders": {str(k): round(v, 4) for k, v in self.occluders.items()},
                "visible_px": int(self.visible_mask.sum()),
                "motion": None if self.motion is None else self.motion.to_json(),
                "notes": list(self.notes)}


def _sub_centroids(n: int) -> np.ndarray:
    """Barycentric (a, b) of the n² equal sub-triangle centroids of a triangle."""
    out = [((3 * i + 1) / (3 * n), (3 * j + 1) / (3 * n))
           for i in range(n) for j in range(n - i)]
    out += [((3 * i + 2) / (3 * n), (3 * j + 2) / (3 * n))
            for i in range(n - 1) for j in range(n - 1 - i)]
    return np.asarray(out)


def sample_surface(V: np.ndarray, F: np.ndarray, spacing: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points on the triangles about ``spacing`` apart: (points, face index, area weight)."""
    tri = V[F]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    n_sub = np.clip(np.ceil(np.sqrt(2 * area) / spacing), 1, 12).astype(int)
    pts, fid, wts = [], [], []
    for n in np.unique(n_sub):
        f = np.nonzero(n_sub == n)[0]
        ab = _sub_centroids(int(n))
        p = tri[f, 0][:, None] + ab[None, :, :1] * e1[f][:, None] + ab[None, :, 1:] * e2[f][:, None]
        pts.append(p.reshape(-1, 3))
        fid.append(np.repeat(f, len(ab)))
        wts.append(np.repeat(area[f] / len(ab), len(ab)))
    return np.concatenate(pts), np.concatenate(fid), np.concatenate(wts)


def _top_normals(V: np.ndarray, F: np.ndarray, top) -> np.ndarray:
    """Unit face normals oriented to the leaf's top side (the twin's ``normal``)."""
    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-18)
    if top is None:
        raise ValueError("the twin leaf has no normal: its top and underside are unknown")
    top = _unit(top, "leaf normal")
    return np.where((n @ top)[:, None] < 0, -n, n)


def predict_coverage(twin, leaf_id: int, motion: LeafMotion | None, T_cam_plant, intrinsics,
                     side: str, *, moved: dict[int, LeafMotion] | None = None,
                     tool_parts_W: list | None = None, masks: bool = True,
                     spacing: float | None = None, rest: bool = True) -> CoveragePrediction:
    """Predicted view coverage of leaf ``leaf_id``'s ``side`` after ``motion``.

    ``motion`` None = the leaf at rest; ``moved`` = neighbours the tool or the moving leaf will
    push; every other twin component occludes; ``tool_parts_W`` (capsules or meshes in W)
    occlude too.  ``masks=False`` skips the per-pixel cast (the optimiser's inner loop: the
    masks then are empty and ``pixel_area`` zero); ``rest=False`` skips the leaf-at-rest pass.
    """
    if side not in SIDES:
        raise ValueError(f"side must be one of {SIDES}, got {side!r}")
    if not isinstance(intrinsics, CameraIntrinsics):
        raise TypeError("intrinsics must be a drivers.interfaces.CameraIntrinsics")
    T_cam_plant = _check_pose(T_cam_plant)
    leaf = twin.component(leaf_id)
    if not leaf.is_leaf:
        raise ValueError(f"twin component {leaf_id} is a {leaf.cls}, not a leaf")
    geo = _twin_geometry(twin)
    if leaf_id not in geo.meshes:
        raise ValueError(f"twin leaf {leaf_id} has no surface to predict coverage on")
    moved = dict(moved or {})
    moved.pop(leaf_id, None)
    T_leaf = None if motion is None else motion.transform()
    V0, F = geo.meshes[leaf_id]
    V = _transformed(V0, T_leaf)
    top = leaf.normal if T_leaf is None or leaf.normal is None else T_leaf[:3, :3] @ leaf.normal
    n_top = _top_normals(V, F, top)
    leaf_area = float(0.5 * np.linalg.norm(np.cross(V[F][:, 1] - V[F][:, 0],
                                                    V[F][:, 2] - V[F][:, 0]), axis=1).sum())

    parts = [(leaf_id, V, F)]
    for cid, (Vc, Fc) in geo.meshes.items():
        if cid == leaf_id:
            continue
        m = moved.get(cid)
        parts.append((cid, _transformed(Vc, None if m is None else m.transform()), Fc))
    parts += [(TOOL_ID, Vt, Ft) for Vt, Ft in _tool_meshes(tool_parts_W)]
    scene = _Scene(parts)

    T_plant_cam = np.linalg.inv(T_cam_plant)
    C = T_plant_cam[:3, 3]
    sp = spacing if spacing is not None else max(1.5e-3, float(np.sqrt(leaf_area / 3000.0)))
    P, fid, w = sample_surface(V, F, sp)
    to_cam = C - P
    dist = np.linalg.norm(to_cam, axis=1)
    facing_dot = np.einsum("ij,ij->i", n_top[fid], to_cam)
    facing = facing_dot < 0 if side == "underside" else facing_dot > 0
    P_cam = P @ T_cam_plant[:3, :3].T + T_cam_plant[:3, 3]
    _, _, inside = _project(P_cam, intrinsics)
    cand = facing & inside
    visible = np.zeros(len(P), bool)
    occ: dict[int, float] = {}
    idx = np.nonzero(cand)[0]
    if len(idx):
        dirs = -to_cam[idx] / dist[idx, None]
        prim, t = scene.cast(C, dirs)
        blocked = (prim >= 0) & (t < dist[idx] - SELF_TOL)
        visible[idx[~blocked]] = True
        hid = scene.tri_id[prim[blocked]]
        for cid in np.unique(hid):
            occ[int(cid)] = float(w[idx[blocked]][hid == cid].sum() / leaf_area)
    coverage = float(w[visible].sum() / leaf_area) if leaf_area > 0 else 0.0

    H, W_ = int(intrinsics.height), int(intrinsics.width)
    vis_mask = np.zeros((H, W_), bool)
    leaf_mask = np.zeros((H, W_), bool)
    px_area = np.zeros((H, W_), np.float64)
    notes = []
    leaf_px = change = tool_px = untooled = None
    px_per_m = float("nan")
    if masks:
        z = (V @ T_cam_plant[:3, :3].T + T_cam_plant[:3, 3])[:, 2]
        if np.any(z > 1e-3):
            px_per_m = float(0.5 * (intrinsics.fx + intrinsics.fy) / np.median(z[z > 1e-3]))
        leaf_mask, vis_mask, leaf_px = _render_leaf(scene, leaf_id, V, n_top, T_cam_plant,
                                                    intrinsics, side)
        if T_leaf is not None:  # what the motion changes in the image (leaf and neighbours)
            pts = [V0, V] + [parts[i][1] for i in range(1, len(parts)) if parts[i][0] in moved]
            box = _box(np.concatenate(pts), T_cam_plant, intrinsics)
            rest_scene = _Scene([(leaf_id, V0, F)] + [
                (cid, Vc, Fc) for cid, (Vc, Fc) in geo.meshes.items() if cid != leaf_id])
            change = _cast_ids(scene, box, T_cam_plant, intrinsics) != _cast_ids(
                rest_scene, box, T_cam_plant, intrinsics)
        Vt = [p[1] for p in parts if p[0] == TOOL_ID and len(p[1])]
        if Vt:  # the tool where nothing is in front of it (one ray per pixel of its box)
            tool_px = _cast_ids(scene, _box(np.concatenate(Vt), T_cam_plant, intrinsics),
                                T_cam_plant, intrinsics) == TOOL_ID
        if T_leaf is not None and Vt:
            lm, vm, la, dep = _render_leaf(_Scene([q for q in parts if q[0] != TOOL_ID]),
                                           leaf_id, V, n_top, T_cam_plant, intrinsics, side,
                                           depth=True)
            box = _widened(_box(V, T_cam_plant, intrinsics), TOOL_MARGIN_PX, intrinsics)
            untooled = LeafWithoutTool(lm, vm, la, dep, _cast_depth(
                _Scene([q for q in parts if q[0] == TOOL_ID]), box, T_cam_plant, intrinsics))
        px_area = np.where(vis_mask, leaf_px, 0.0)
        a_px = float(px_area.sum())
        if a_px > 0 and coverage > 0:
            # pixels at grazing angles carry too little area (1/cos is capped, centres miss
            # slivers): scale to the sampled area so the mask sums to the predicted coverage
            scale = coverage * leaf_area / a_px
            px_area *= scale
            leaf_px *= scale
            if untooled is not None:
                untooled.leaf_pixel_area[:] *= scale
            if abs(scale - 1) > 0.15:
                notes.append(f"pixel areas scaled by {scale:.2f} to the sampled visible area "
                             "(grazing view or a leaf a few pixels wide)")
    out = CoveragePrediction(coverage, side, leaf_area, vis_mask, leaf_mask, px_area, occ,
                             leaf_id=int(leaf_id), facing=float(w[facing].sum() / leaf_area),
                             in_image=float(w[inside].sum() / leaf_area),
                             leaf_pixel_area=leaf_px, change_mask=change, tool_mask=tool_px,
                             px_per_m=px_per_m, motion=motion, notes=notes)
    out.untooled = untooled
    if masks and rest:  # the leaf at rest: what the before image shows, what a slip leaves
        r = out if T_leaf is None else predict_coverage(
            twin, leaf_id, None, T_cam_plant, intrinsics, side, spacing=spacing, rest=False)
        out.rest_coverage = r.coverage
        out.rest_leaf_mask, out.rest_visible_mask = r.leaf_mask, r.visible_mask
    if motion is not None:
        def repredict(angle: float, hinge: np.ndarray | None = None) -> CoveragePrediction:
            m = LeafMotion(motion.hinge if hinge is None else hinge, motion.axis, angle)
            return predict_coverage(twin, leaf_id, m, T_cam_plant, intrinsics, side,
                                    moved=moved, tool_parts_W=tool_parts_W, spacing=spacing,
                                    rest=False)
        out.repredict = repredict
    return out


def _box(points: np.ndarray, T_cam_plant: np.ndarray, intr: CameraIntrinsics):
    """Pixel box (u0, v0, u1, v1) around the image of ``points``, or None if none is seen."""
    H, W_ = int(intr.height), int(intr.width)
    uv, valid, inside = _project(points @ T_cam_plant[:3, :3].T + T_cam_plant[:3, 3], intr)
    if not inside.any():
        return None
    ok = uv[valid]
    u0, v0 = np.clip(np.floor(ok.min(0)) - 3, 0, [W_ - 1, H - 1]).astype(int)
    u1, v1 = np.clip(np.ceil(ok.max(0)) + 4, 0, [W_, H]).astype(int)
    return int(u0), int(v0), int(u1), int(v1)


def _cast_box(scene: _Scene, box, T_cam_plant: np.ndarray, intr: CameraIntrinsics
              ) -> tuple[np.ndarray, np.ndarray]:
    """One ray per pixel of ``box`` (u0, v0, u1, v1): first triangle hit (−1 none) and its
    distance along the ray (inf none), each (v1 − v0, u1 − u0)."""
    u0, v0, u1, v1 = box
    rays, _, _ = _lens(_dist_key(intr))
    R_pc = T_cam_plant[:3, :3].T
    d = rays[v0:v1, u0:u1].reshape(-1, 3).astype(np.float64) @ R_pc.T
    prim, t = scene.cast(-R_pc @ T_cam_plant[:3, 3], d)
    return prim.reshape(v1 - v0, u1 - u0), t.reshape(v1 - v0, u1 - u0)


def _cast_ids(scene: _Scene, box, T_cam_plant: np.ndarray, intr: CameraIntrinsics
              ) -> np.ndarray:
    """Component id per pixel in ``box`` (0 nothing), −2 outside it."""
    ids = np.full((int(intr.height), int(intr.width)), -2, np.int64)
    if box is None:
        return ids
    u0, v0, u1, v1 = box
    prim, _ = _cast_box(scene, box, T_cam_plant, intr)
    ids[v0:v1, u0:u1] = np.where(prim >= 0, scene.tri_id[np.maximum(prim, 0)], 0)
    return ids


def _widened(box, margin: int, intr: CameraIntrinsics):
    """Pixel box ``box`` grown by ``margin`` on every side, within the image."""
    if box is None:
        return None
    u0, v0, u1, v1 = box
    return (max(u0 - margin, 0), max(v0 - margin, 0), min(u1 + margin, int(intr.width)),
            min(v1 + margin, int(intr.height)))


def _cast_depth(scene: _Scene, box, T_cam_plant: np.ndarray, intr: CameraIntrinsics
                ) -> np.ndarray:
    """Distance along each pixel's ray in ``box`` to the first hit (inf: none, or outside)."""
    depth = np.full((int(intr.height), int(intr.width)), np.inf)
    if box is not None:
        u0, v0, u1, v1 = box
        depth[v0:v1, u0:u1] = _cast_box(scene, box, T_cam_plant, intr)[1]
    return depth


def _render_leaf(scene: _Scene, leaf_id: int, V: np.ndarray, n_top: np.ndarray,
                 T_cam_plant: np.ndarray, intr: CameraIntrinsics, side: str,
                 depth: bool = False):
    """Per-pixel cast over the leaf's image box: (leaf mask, hidden-side mask, m² of leaf
    surface per leaf pixel[, distance along the ray to the leaf, inf elsewhere])."""
    H, W_ = int(intr.height), int(intr.width)
    leaf_mask = np.zeros((H, W_), bool)
    vis = np.zeros((H, W_), bool)
    area = np.zeros((H, W_), np.float64)
    dist = np.full((H, W_), np.inf)
    box = _box(V, T_cam_plant, intr)
    if box is None:
        return (leaf_mask, vis, area, dist) if depth else (leaf_mask, vis, area)
    u0, v0, u1, v1 = box
    rays, omega, _ = _lens(_dist_key(intr))
    R_pc = T_cam_plant[:3, :3].T
    d_cam = rays[v0:v1, u0:u1].reshape(-1, 3).astype(np.float64)
    d = d_cam @ R_pc.T
    C = -R_pc @ T_cam_plant[:3, 3]
    prim, t = scene.cast(C, d)
    hit = prim >= 0
    on_leaf = np.zeros(len(d), bool)
    on_leaf[hit] = scene.tri_id[prim[hit]] == leaf_id
    sub_leaf = on_leaf.reshape(v1 - v0, u1 - u0)
    leaf_mask[v0:v1, u0:u1] = sub_leaf
    k = np.nonzero(on_leaf)[0]
    tri_local = prim[k] - _first_triangle(scene, leaf_id)
    cos = np.einsum("ij,ij->i", n_top[tri_local], d[k])
    hidden = cos > 0 if side == "underside" else cos < 0
    a = np.zeros(len(d))
    a[k] = t[k] ** 2 * omega[v0:v1, u0:u1].ravel()[k] / np.maximum(np.abs(cos), MIN_COS)
    sel = np.zeros(len(d), bool)
    sel[k[hidden]] = True
    vis[v0:v1, u0:u1] = sel.reshape(v1 - v0, u1 - u0)
    area[v0:v1, u0:u1] = a.reshape(v1 - v0, u1 - u0)
    if not depth:
        return leaf_mask, vis, area
    dist[v0:v1, u0:u1] = np.where(on_leaf, t, np.inf).reshape(v1 - v0, u1 - u0)
    return leaf_mask, vis, area, dist


def _first_triangle(scene: _Scene, cid: int) -> int:
    return int(np.argmax(scene.tri_id == cid))


def ring_tool_parts(T_plant_tcp: np.ndarray, tool_cfg: dict | None = None,
                    segments: int = 16) -> list[tuple[str, np.ndarray, np.ndarray, float]]:
    """The ring tool at TCP pose ``T_plant_tcp`` (W) as capsules for ``tool_parts_W``: the
    ring's centre line in ``segments`` pieces and the handle along TCP −x (ring_tool.yaml)."""
    if tool_cfg is None:
        from drivers.ring_tool import load_ring_tool_config

        tool_cfg = load_ring_tool_config()
    ring, handle = tool_cfg["ring"], tool_cfg["handle"]
    rt = float(ring["tube_radius"])
    rc = float(ring["inner_radius"]) + rt
    T = np.asarray(T_plant_tcp, np.float64)
    phi = 2 * np.pi * np.arange(segments + 1) / segments
    pts = np.stack([rc * np.cos(phi), rc * np.sin(phi), 0 * phi], 1) @ T[:3, :3].T + T[:3, 3]
    out = [(f"ring#{k}", pts[k], pts[k + 1], rt) for k in range(segments)]
    a = T[:3, :3] @ [-(rc + rt), 0, 0] + T[:3, 3]
    b = T[:3, :3] @ [-(rc + rt + float(handle["length"])), 0, 0] + T[:3, 3]
    out.append(("handle", a, b, float(handle["radius"])))
    return out


def ring_tool_points(T_plant_tcp: np.ndarray, tool_cfg: dict | None = None,
                     n: int = 32) -> np.ndarray:
    """Points on the ring's upper and lower faces at TCP pose ``T_plant_tcp`` (W): what pushes
    leaves (for :func:`pushed_leaves`' ``tool_sweep_W``)."""
    if tool_cfg is None:
        from drivers.ring_tool import load_ring_tool_config

        tool_cfg = load_ring_tool_config()
    rt = float(tool_cfg["ring"]["tube_radius"])
    rc = float(tool_cfg["ring"]["inner_radius"]) + rt
    phi = 2 * np.pi * np.arange(n) / n
    c = np.stack([rc * np.cos(phi), rc * np.sin(phi), 0 * phi], 1)
    P = np.vstack([c + [0, 0, rt], c - [0, 0, rt]])
    T = np.asarray(T_plant_tcp, np.float64)
    return P @ T[:3, :3].T + T[:3, 3]


# The closed-loop measurement lives in its own module (image work, not geometry); the contract
# names it here too.
from plans.coverage_image import MeasuredCoverage, measure_coverage  # noqa: E402

__all__ = ["SIDES", "TOOL_ID", "CoveragePrediction", "LeafMotion", "MeasuredCoverage",
           "leaf_hinge", "leaf_motion_from_tool", "lift_axis", "measure_coverage",
           "predict_coverage", "pushed_leaves", "ring_tool_parts", "ring_tool_points"]
