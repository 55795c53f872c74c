"""The collision world: the arm's capsules against the site and the plant, as FCL objects.

Why this shape: FCL answers "do these two solids touch", but its meshes are surfaces, so a link
buried inside the pot or a stem would pass unnoticed.  Pot and stems are therefore FCL
*primitives* (solid cylinder, solid capsules); only leaves — thin sheets, which have no inside —
are surface meshes.  The clearance margin is applied on the robot side: every capsule is
inflated by it, which is the same test as inflating every obstacle (a Minkowski sum is
symmetric) and keeps leaf meshes exact.

Broad phase is an axis-aligned box test in numpy; only overlapping pairs go to FCL.  Self
collision between non-adjacent arm links is a vectorised capsule-distance test.

Contact rules: ``allowed`` is a set of ``(link, obstacle)`` pairs that may touch in a given
segment (the ring tool and the target leaf, during manipulation only); anything else touching
makes a state invalid.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import fcl
import numpy as np

from plans.errors import PlantModelError
from plans.geometry import frame_z_along, segment_distances
from plans.plant_obstacles import PlantObstacles, leaf_surface_mesh
from plans.robot_model import RobotModel

AllowedContacts = frozenset  # of (link name, obstacle name)


def _transform(T: np.ndarray) -> fcl.Transform:
    return fcl.Transform(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


@dataclass
class Obstacle:
    """A named solid (or, for leaves, surface) in the world frame."""

    name: str
    kind: str  # "site", "body", "pot", "stem", "leaf"
    obj: fcl.CollisionObject
    lo: np.ndarray  # world AABB
    hi: np.ndarray
    plant: bool = False
    points: np.ndarray | None = None  # surface sample (world), for distances to the plant


@dataclass(frozen=True)
class Hit:
    link: str
    obstacle: str


def box_obstacle(name: str, center, size, kind: str = "site") -> Obstacle:
    c, s = np.asarray(center, float), np.asarray(size, float)
    if np.any(s <= 0):
        raise ValueError(f"box {name!r}: size must be positive, got {s.tolist()}")
    T = np.eye(4)
    T[:3, 3] = c
    obj = fcl.CollisionObject(fcl.Box(*s), _transform(T))
    return Obstacle(name, kind, obj, c - s / 2, c + s / 2)


def cylinder_obstacle(name: str, center_xy, radius: float, z0: float, z1: float,
                      kind: str = "site", plant: bool = False) -> Obstacle:
    if not (radius > 0 and z1 > z0):
        raise ValueError(f"cylinder {name!r}: needs radius > 0 and z1 > z0")
    T = np.eye(4)
    T[:3, 3] = [center_xy[0], center_xy[1], (z0 + z1) / 2]
    lo = np.array([center_xy[0] - radius, center_xy[1] - radius, z0])
    hi = np.array([center_xy[0] + radius, center_xy[1] + radius, z1])
    return Obstacle(name, kind, fcl.CollisionObject(fcl.Cylinder(radius, z1 - z0), _transform(T)),
                    lo, hi, plant)


def capsule_obstacle(name: str, a, b, radius: float, kind: str = "stem",
                     plant: bool = True) -> Obstacle:
    a, b = np.asarray(a, float), np.asarray(b, float)
    T = frame_z_along(a, b)
    length = float(np.linalg.norm(b - a))
    geom = fcl.Capsule(radius, max(length, 1e-9))
    return Obstacle(name, kind, fcl.CollisionObject(geom, _transform(T)),
                    np.minimum(a, b) - radius, np.maximum(a, b) + radius, plant)


def _box_corners(lo, hi) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                     for z in (lo[2], hi[2])])


def mesh_bvh(name: str, vertices, faces) -> tuple[fcl.BVHModel, np.ndarray]:
    """An FCL BVH of a triangle mesh, and its vertices as float64 (n, 3)."""
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64).reshape(-1, 3))
    f = np.ascontiguousarray(np.asarray(faces, dtype=np.int64).reshape(-1, 3))
    if len(f) == 0:
        raise PlantModelError(f"{name}: mesh has no triangles")
    m = fcl.BVHModel()
    m.beginModel(len(v), len(f))
    m.addSubModel(v, f)
    m.endModel()
    return m, v


def mesh_obstacle(name: str, vertices, faces, kind: str = "leaf", plant: bool = True) -> Obstacle:
    m, v = mesh_bvh(name, vertices, faces)
    return Obstacle(name, kind, fcl.CollisionObject(m, fcl.Transform()), v.min(0), v.max(0), plant,
                    points=v)


class CollisionWorld:
    """Robot + obstacles; answers whether a configuration is valid under a contact rule.

    ``clearance``: robot capsules are inflated by this against obstacles (m).
    ``static``: site obstacles (world frame).  Plant obstacles come from :meth:`set_plant`.
    ``workspace``: a world box ``(lo, hi)`` every capsule end must stay in (the controller's
    workspace limit), or None.
    """

    def __init__(self, robot: RobotModel, static: list[Obstacle] | None = None, *,
                 clearance: float = 0.01, self_clearance: float = 0.0,
                 workspace: tuple[np.ndarray, np.ndarray] | None = None):
        if clearance < 0 or self_clearance < 0:
            raise ValueError("clearances must be ≥ 0")
        self.robot = robot
        self.clearance = float(clearance)
        self.self_clearance = float(self_clearance)
        self.workspace = None if workspace is None else (np.asarray(workspace[0], float),
                                                         np.asarray(workspace[1], float))
        self.obstacles: list[Obstacle] = []
        self._caps = [c for c in robot.capsules if not robot.is_static(c.link)]
        self._caps_T_link = [frame_z_along(c.a, c.b) for c in self._caps]
        self._robot_objs = [
            fcl.CollisionObject(fcl.Capsule(c.radius + self.clearance,
                                            float(np.linalg.norm(c.b - c.a))), fcl.Transform())
            for c in self._caps]
        self._cap_links = np.array([c.link for c in self._caps])
        self._cap_r = np.array([c.radius for c in self._caps])
        links = sorted({c.link for c in self._caps}, key=lambda n: robot.frame_ids[n])
        self._link_fids = [robot.frame_ids[n] for n in links]
        self._cap_link_idx = np.array([links.index(c.link) for c in self._caps])
        self._cap_a = np.array([c.a for c in self._caps])
        self._cap_b = np.array([c.b for c in self._caps])
        self._body_skip: set[str] = set()
        for c, a, b in robot.capsules_world(np.zeros(7)):  # the torso: a fixed obstacle
            if robot.is_static(c.link):
                self.obstacles.append(capsule_obstacle(c.link, a, b, c.radius, kind="body",
                                                       plant=False))
        self._pairs = self._self_pairs()
        for o in static or []:
            self.add(o)
        self.plant: PlantObstacles | None = None
        self.T_world_plant: np.ndarray | None = None
        self._parts_cache = None
        self._tool_caps = None
        self._refresh()

    # ---- building ----------------------------------------------------------------------
    def add(self, o: Obstacle) -> None:
        if any(x.name == o.name for x in self.obstacles):
            raise ValueError(f"obstacle name {o.name!r} used twice")
        self.obstacles.append(o)
        self._refresh()

    def _refresh(self) -> None:
        self._lo = np.array([o.lo for o in self.obstacles]).reshape(-1, 3)
        self._hi = np.array([o.hi for o in self.obstacles]).reshape(-1, 3)
        self._names = [o.name for o in self.obstacles]

    def set_plant(self, plant: PlantObstacles, T_world_plant: np.ndarray, *,
                  leaf_max_edge: float = 0.03) -> None:
        """Replace the plant obstacles: pot cylinder, stem capsules, a surface mesh per leaf.

        The plant's solids and leaf BVHs are built once per plant model (in its own frame) and
        only placed again when the plant moves (each plate angle of an inspection): a BVH build
        costs ~50 ms per leaf, a placement microseconds."""
        T = np.asarray(T_world_plant, dtype=np.float64)
        R, t = T[:3, :3], T[:3, 3]
        if abs(R[2, 2] - 1) > 1e-6:
            raise PlantModelError("the plant must stand upright (plant z = world z) for the "
                                  "pot cylinder; got a tilted T_world_plant")
        parts = self._plant_parts(plant, leaf_max_edge)
        self.obstacles = [o for o in self.obstacles if not o.plant]
        for name, kind, geom, T_local, pts, pad in parts:
            obj = fcl.CollisionObject(geom, _transform(T if T_local is None else T @ T_local))
            P = pts @ R.T + t
            lo, hi = P.min(0) - pad, P.max(0) + pad
            if kind == "pot":  # upright: its box is the square round its axis, exactly
                r = plant.pot.radius
                lo, hi = np.r_[t[:2] - r, t[2]], np.r_[t[:2] + r, t[2] + plant.pot.height]
            self.obstacles.append(Obstacle(name, kind, obj, lo, hi, True,
                                           points=P if kind == "leaf" else None))
        self.plant, self.T_world_plant = plant, T
        self._refresh()

    def _plant_parts(self, plant: PlantObstacles, leaf_max_edge: float) -> list:
        """(name, kind, FCL geometry, its pose in the plant frame or None for a mesh, points
        bounding it in the plant frame, AABB padding) — cached for the last plant model (models
        are replaced, not edited in place; a changed leaf or stem list is seen)."""
        key = (id(plant), id(plant.leaves), len(plant.leaves), id(plant.stems),
               len(plant.stems), plant.pot.radius, plant.pot.height, float(leaf_max_edge))
        c = self._parts_cache
        if c is not None and c[0] == key and c[1] is plant:
            return c[2]
        plant.validate()
        parts = []
        pot = plant.pot
        Tp = np.eye(4)
        Tp[2, 3] = pot.height / 2
        ring = np.array([[sx * pot.radius, sy * pot.radius, z] for sx in (-1, 1)
                         for sy in (-1, 1) for z in (0.0, pot.height)])
        parts.append(("pot", "pot", fcl.Cylinder(pot.radius, pot.height), Tp, ring, 0.0))
        for s in plant.stems:
            P = np.asarray(s.polyline, float)
            for k in range(len(P) - 1):
                a, b = P[k], P[k + 1]
                geom = fcl.Capsule(s.radius, max(float(np.linalg.norm(b - a)), 1e-9))
                parts.append((s.name if len(P) == 2 else f"{s.name}#{k}", "stem", geom,
                              frame_z_along(a, b), np.array([a, b]), float(s.radius)))
        for lf in plant.leaves:
            if lf.vertices is not None and lf.faces is not None and len(lf.faces):
                v, f = np.asarray(lf.vertices, float), np.asarray(lf.faces)
            else:
                v, f = leaf_surface_mesh(lf.points, max_edge=leaf_max_edge)
            m, v = mesh_bvh(lf.name, v, f)
            parts.append((lf.name, "leaf", m, None, v, 0.0))
        self._parts_cache = (key, plant, parts)
        return parts

    def with_clearance(self, clearance: float) -> CollisionWorld:
        """The same obstacles with the robot inflated by another ``clearance`` — e.g. a tighter
        margin for the short straight moves at the target leaf than for the transit.  The copy
        shares the plant-geometry cache; call :meth:`set_plant` on each world when the plant
        moves (cheap once built)."""
        if clearance < 0:
            raise ValueError("clearances must be ≥ 0")
        w = copy.copy(self)
        w.clearance = float(clearance)
        w.obstacles = list(self.obstacles)
        w._robot_objs = [fcl.CollisionObject(fcl.Capsule(c.radius + w.clearance,
                                                         float(np.linalg.norm(c.b - c.a))),
                                             fcl.Transform()) for c in self._caps]
        w._refresh()
        return w

    def _self_pairs(self) -> np.ndarray:
        """Capsule pairs checked for self collision: links two or more joints apart that do
        not already touch at the zero configuration (those are built touching)."""
        r = self.robot
        depth = {}
        for c in self._caps:
            j, d = r.parent_joint[c.link], 0
            while j != 0:
                d += 1
                j = r.model.parents[j]
            depth[c.link] = d
        Q0 = np.zeros(7)
        world = r.capsules_world(Q0)
        ends = {id(c): (a, b) for c, a, b in world}
        pairs = []
        for i, ci in enumerate(self._caps):
            for k in range(i + 1, len(self._caps)):
                ck = self._caps[k]
                if abs(depth[ci.link] - depth[ck.link]) < 2:
                    continue
                (a0, a1), (b0, b1) = ends[id(ci)], ends[id(ck)]
                d = segment_distances(a0[None], a1[None], b0[None], b1[None])[0]
                if d < ci.radius + ck.radius + self.self_clearance:
                    continue
                pairs.append((i, k))
        return np.array(pairs, dtype=np.int64).reshape(-1, 2)

    # ---- queries -----------------------------------------------------------------------
    def obstacle(self, name: str) -> Obstacle:
        for o in self.obstacles:
            if o.name == name:
                return o
        raise KeyError(f"no obstacle {name!r}")

    def _capsule_ends(self, q) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """World rotation/translation of each capsule's link and the capsule ends at ``q``."""
        R, t = self.robot.frames_world(q, self._link_fids)
        Rc, tc = R[self._cap_link_idx], t[self._cap_link_idx]
        A = (Rc @ self._cap_a[:, :, None])[:, :, 0] + tc
        B = (Rc @ self._cap_b[:, :, None])[:, :, 0] + tc
        return R, t, A, B

    def collisions(self, q, allowed: frozenset = frozenset(), *, first: bool = False,
                   with_self: bool = True) -> list[Hit]:
        """What the arm at ``q`` touches that the contact rule does not allow."""
        R, t, A, B = self._capsule_ends(q)
        self._last_points = np.vstack([A, B])
        hits: list[Hit] = []
        if self.workspace is not None:
            lo, hi = self.workspace
            out = np.any((A < lo) | (A > hi) | (B < lo) | (B > hi), axis=1)
            for ci in np.flatnonzero(out):
                hits.append(Hit(str(self._cap_links[ci]), "workspace"))
                if first:
                    return hits
        if with_self and len(self._pairs):
            i, k = self._pairs[:, 0], self._pairs[:, 1]
            d = segment_distances(A[i], B[i], A[k], B[k])
            bad = d < self._cap_r[i] + self._cap_r[k] + self.self_clearance
            for n in np.flatnonzero(bad):
                hits.append(Hit(str(self._cap_links[i[n]]), str(self._cap_links[k[n]])))
                if first:
                    return hits
        if not len(self.obstacles):
            return hits
        r = (self._cap_r + self.clearance)[:, None]
        clo, chi = np.minimum(A, B) - r, np.maximum(A, B) + r
        lo, hi = self._lo, self._hi
        over = clo[:, None, 0] <= hi[None, :, 0]  # per-axis tests: faster than one 3-D all()
        for ax in range(3):
            if ax:
                over &= clo[:, None, ax] <= hi[None, :, ax]
            over &= chi[:, None, ax] >= lo[None, :, ax]
        req = fcl.CollisionRequest()
        placed = set()
        seen = set()
        for ci, oi in zip(*np.nonzero(over), strict=True):
            link, name = str(self._cap_links[ci]), self._names[oi]
            if (link, name) in allowed or (link, name) in seen:
                continue
            if self.obstacles[oi].kind == "body" and link in ("link_1_r", "link_2_r"):
                continue  # the shoulder's first two links are mounted against the torso
            if ci not in placed:
                li = self._cap_link_idx[ci]
                Tl = self._caps_T_link[ci]
                self._robot_objs[ci].setTransform(fcl.Transform(
                    np.ascontiguousarray(R[li] @ Tl[:3, :3]), R[li] @ Tl[:3, 3] + t[li]))
                placed.add(ci)
            if fcl.collide(self._robot_objs[ci], self.obstacles[oi].obj, req,
                           fcl.CollisionResult()):
                seen.add((link, name))
                hits.append(Hit(link, name))
                if first:
                    return hits
        return hits

    def tool_collisions(self, T_world_tcp, allowed: frozenset = frozenset(), *,
                        first: bool = False) -> list[Hit]:
        """What the tool alone would touch with its TCP at ``T_world_tcp`` — no IK needed, so
        goal poses whose tool is already blocked are dropped before any arm is solved for.
        Vectorised over the tool's capsules (a placement search asks this thousands of times);
        ``first``: stop at the first hit."""
        if self._tool_caps is None:
            r = self.robot
            idx = [ci for ci, c in enumerate(self._caps) if c.link in r.tool_links]
            T_fc = np.array([r.T_flange_link(self._caps[ci].link) @ self._caps_T_link[ci]
                             for ci in idx]).reshape(-1, 4, 4)
            half = np.array([np.linalg.norm(self._caps[ci].b - self._caps[ci].a) / 2
                             for ci in idx])
            self._tool_caps = (np.array(idx, int), T_fc, half,
                               np.linalg.inv(r.tool["T_flange_tcp"]))
        idx, T_fc, half, T_tcp_flange = self._tool_caps
        if not len(idx):
            return []
        T_world_flange = np.asarray(T_world_tcp, float) @ T_tcp_flange
        T = np.einsum("ij,njk->nik", T_world_flange, T_fc)
        c, ax = T[:, :3, 3], T[:, :3, 2]
        a, b = c - ax * half[:, None], c + ax * half[:, None]
        hits: list[Hit] = []
        if self.workspace is not None:
            wlo, whi = self.workspace
            out = ((a < wlo) | (a > whi) | (b < wlo) | (b > whi)).any(1)
            if out.any():
                hits.append(Hit(str(self._cap_links[idx[np.argmax(out)]]), "workspace"))
                if first:
                    return hits
        if not len(self.obstacles):
            return hits
        rad = (self._cap_r[idx] + self.clearance)[:, None]
        lo, hi = np.minimum(a, b) - rad, np.maximum(a, b) + rad
        over = ((lo[:, None, :] <= self._hi[None]) & (hi[:, None, :] >= self._lo[None])).all(2)
        req = fcl.CollisionRequest()
        placed = set()
        for k, oi in zip(*np.nonzero(over), strict=True):
            ci = idx[k]
            link, name = str(self._cap_links[ci]), self._names[oi]
            if (link, name) in allowed or Hit(link, name) in hits:
                continue
            if k not in placed:
                self._robot_objs[ci].setTransform(_transform(T[k]))
                placed.add(k)
            if fcl.collide(self._robot_objs[ci], self.obstacles[oi].obj, req,
                           fcl.CollisionResult()):
                hits.append(Hit(link, name))
                if first:
                    return hits
        return hits

    def check_state(self, q, allowed: frozenset = frozenset()) -> tuple[bool, np.ndarray]:
        """(valid, the robot's surface points at ``q``) — one FK for both (motion checks)."""
        q = self.robot._q(q)
        if not self.robot.within_limits(q):
            return False, None
        ok = not self.collisions(q, allowed, first=True)
        return ok, self._last_points

    def is_valid(self, q, allowed: frozenset = frozenset()) -> bool:
        """Within the joint limits and touching nothing the rule forbids."""
        if not self.robot.within_limits(q):
            return False
        return not self.collisions(q, allowed, first=True)

    def plant_points(self, skip=frozenset(), box_points=None) -> np.ndarray:
        """World points on the plant model (leaf vertices, stem and pot boxes' corners).

        ``skip``: obstacle names left out; ``box_points(lo, hi)``: the points standing for an
        obstacle with none of its own (default: its box's eight corners).
        """
        pts = [np.zeros((0, 3))]
        for o in self.obstacles:
            if not o.plant or o.name in skip:
                continue
            if o.points is not None:
                pts.append(o.points)
            else:
                pts.append((box_points or _box_corners)(o.lo, o.hi))
        return np.concatenate(pts)
