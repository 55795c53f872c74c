"""The paper's inspection primitives — rotation alignment, tool positioning, manipulation —
each ending in a collision-checked :class:`~plans.plan_file.Plan`.

Why one module: the three primitives share one leaf model (centre, top normal, principal axis
q_i, hinge) taken from the twin, and the plan is only meaningful for all three together (the
turntable angle moves the plant in the arm's world; the tool pose decides which motions can
follow).  Everything here reads the twin and the registration, never simulator truth.

Frames: W = plant frame (the twin's), ``world`` = the station world of the planner
(site.T_world_base · T_base_plant puts W there), ``cam`` = inspection camera (OpenCV axes).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from drivers.interfaces import JointLimits
from plans.approach import leaf_tool_pose, timed_and_checked
from plans.cartesian import cartesian_path
from plans.collision_world import CollisionWorld
from plans.errors import (
    CartesianPathError,
    GoalInCollisionError,
    NoPathError,
    PlanningError,
    PlantModelError,
    UnreachableError,
)
from plans.kinematics import IKSolver
from plans.plan_file import Plan, PlanSegment, world_digest
from plans.planner import JointPlanner, goal_configuration
from plans.timing import TimingSettings

SIDES = {"lift": "below", "push": "above"}
PETIOLE_REACH = 0.02  # m: a side stem ending this close to the blade base is its petiole
ROSETTE_PETIOLE = 0.05  # m: a petiole this long from low on the main stem is a rosette's


def _unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    n = np.linalg.norm(v)
    if n < 1e-12:
        raise PlantModelError("a zero-length direction in the leaf model")
    return v / n


def rotation(axis, angle: float) -> np.ndarray:
    """3×3 right-handed rotation by ``angle`` about unit ``axis`` (Rodrigues)."""
    a = _unit(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def transform(T: np.ndarray, p) -> np.ndarray:
    return np.asarray(T, float)[:3, :3] @ np.asarray(p, float) + np.asarray(T, float)[:3, 3]


# ---- the leaf ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class LeafModel:
    """One twin leaf as the primitives need it (in whatever frame it was transformed to).

    ``axis`` is q_i (blade base → tip) made orthogonal to ``normal`` (the top side, up-ish);
    ``hinge`` is where the leaf turns when lifted: the petiole's attachment on its stem if the
    twin knows the petiole, else the blade base; ``length`` the longest box extent (the paper's
    d is a fraction of it)."""

    leaf_id: int
    centre: np.ndarray
    normal: np.ndarray
    axis: np.ndarray
    hinge: np.ndarray
    length: float
    points: np.ndarray
    petiole: int | None = None  # twin id of its petiole (the ring may touch it with the blade)
    hinges: tuple = ()  # hinge hypotheses, most likely first (``hinge`` is one of them)

    @property
    def hinge_axis(self) -> np.ndarray:
        """Unit axis a lift turns the leaf about (right-handed, + lifts the tip toward +normal):
        level, across the blade's heading — its petiole bends in the upright plane through the
        heading, whatever the blade's roll about its midrib.  The axis in the blade's own plane
        (before) tilted with the roll: 1–12° off on the 24 inspection-bench leaves, enough to
        turn a leaf seen near edge-on to the wrong face (bench inspection, eight presets:
        predicted vs true coverage of the moved leaves 0.100 → 0.076, observed 7 → 9 of 16)."""
        a = _unit(np.cross(self.axis, self.normal))
        up = np.array([0.0, 0.0, 1.0])  # the plant frame's z (the pot's axis)
        h = self.axis - (self.axis @ up) * up
        if np.linalg.norm(h) < 0.1:  # an upright blade: across it, in its plane
            return a
        lv = _unit(np.cross(h, up))
        return lv if lv @ a >= 0 else -lv

    def transformed(self, T: np.ndarray) -> LeafModel:
        R = np.asarray(T, float)[:3, :3]
        return replace(self, centre=transform(T, self.centre), normal=R @ self.normal,
                       axis=R @ self.axis, hinge=transform(T, self.hinge),
                       points=np.asarray(self.points) @ R.T + np.asarray(T)[:3, 3],
                       hinges=tuple(transform(T, h) for h in self.hinges))

    def with_hinge(self, k: int) -> LeafModel:
        """The same leaf under hinge hypothesis ``k`` (0 = the most likely)."""
        if not self.hinges:
            return self
        return replace(self, hinge=np.asarray(self.hinges[min(k, len(self.hinges) - 1)]))

    def blade_point(self, offset: float, across: float = 0.0) -> np.ndarray:
        """The point ``offset`` m along q_i and ``across`` m sideways (n × q_i) from the centre."""
        return self.centre + offset * self.axis + across * np.cross(self.normal, self.axis)

    def lever(self, offset: float, across: float = 0.0) -> float:
        """Distance from the hinge axis of the blade point ``offset`` m along q_i (and
        ``across`` m sideways) from the centre."""
        v = self.blade_point(offset, across) - self.hinge
        a = self.hinge_axis
        return float(np.linalg.norm(v - (v @ a) * a))

    def normal_rate(self, offset: float, across: float = 0.0) -> float:
        """How fast (m/rad) the blade point ``offset`` along q_i and ``across`` sideways from
        the centre moves along the top normal as the leaf turns by +β about its hinge:
        n·(a × (p − h)).

        Why: the ring pushes along the blade normal only (it slides along the blade), so it can
        turn the leaf only from the side that point moves away from.  For a hinge below and
        behind the blade (a petiole rising to it) this is > 0 and a lift comes from below; for
        a blade hanging from a hinge that projects tipward of the point (a drooping leaf on a
        long petiole) it is < 0: +β moves the point toward −normal, and a ring below would
        follow the arc away from the blade."""
        p = self.blade_point(offset, across)
        return float(self.normal @ np.cross(self.hinge_axis, p - self.hinge))


def leaf_model(twin, leaf_id: int) -> LeafModel:
    """The :class:`LeafModel` of twin leaf ``leaf_id`` in the plant frame W."""
    try:
        c = twin.component(int(leaf_id))
    except KeyError:
        raise PlantModelError(f"the twin has no component {leaf_id}") from None
    if not c.is_leaf:
        raise PlantModelError(f"twin component {leaf_id} is a {c.cls}, not a leaf")
    pts = np.asarray(c.points, float).reshape(-1, 3)
    if len(pts) < 3:
        raise PlantModelError(f"twin leaf {leaf_id} has {len(pts)} points; need ≥ 3")
    centre = np.asarray(c.centre, float)
    if c.normal is not None:
        n = _unit(c.normal)
    else:
        n = np.linalg.svd(pts - pts.mean(0), full_matrices=False)[2][2]
        n = n if n[2] >= 0 else -n
    q = np.asarray(c.direction, float)
    q = q - (q @ n) * n
    if np.linalg.norm(q) < 1e-6:
        raise PlantModelError(f"twin leaf {leaf_id}: principal axis along its normal")
    base = np.asarray(c.base if c.base is not None else centre - 0.5 * q, float)
    petiole, hinges = None, []
    chain = _stem_chain(twin, c, base)
    if chain:
        petiole = int(chain[0].id)
        hinges.append(np.asarray(chain[0].polyline.points[0], float))  # petiole on its stem
        if len(chain) > 1:  # the stem it starts on, where that reaches the main stem
            hinges.append(np.asarray(chain[-1].polyline.points[0], float))
    crown = rosette_crown(twin)
    if crown is not None:  # a rosette's leaf may turn where its petiole leaves the crown
        hinges.append(crown)
    hinges.append(base)  # the blade base, nearest the blade: last
    # the petiole's own start first: where the twin's chain has more than one side stem (the
    # peppers' and chroma-belize's branches) the petiole starts on a branch, and the chain's
    # far end is the branch's start on the main stem.  Twins from sampled clouds, eight presets,
    # leaves > 5 cm: in all 12 such chains the petiole's start was nearer the true attachment
    # (0.3–8.6 cm) than the chain's far end (1.9–13 cm), which the old farthest-first order
    # planned under first.  (Rosettes' chains are one petiole long: their order is unchanged.)
    hinge = hinges[0]
    s = c.shape
    length = float("nan") if s is None else float(s.length_obb)
    if not np.isfinite(length) and s is not None:
        length = float(s.length)
    if not np.isfinite(length) or length <= 0:
        length = float(np.ptp(pts @ _unit(q)))
    return LeafModel(int(leaf_id), centre, n, _unit(q), hinge, length, pts, petiole,
                     tuple(hinges))


def _rosette_petiole(main: np.ndarray, along: np.ndarray, stem) -> bool:
    """Whether side stem ``stem`` leaves the main stem (polyline ``main``, base first; ``along``
    its arc length at each point) lower along it than its own length: a long petiole from the
    crown, not a short one up a stem."""
    length = stem.polyline.length()
    k = int(np.argmin(np.linalg.norm(main - np.asarray(stem.polyline.points[0], float), axis=1)))
    return length >= ROSETTE_PETIOLE and along[k] < length


def rosette_crown(twin) -> np.ndarray | None:
    """The main stem's base when the twin is a rosette's (most side stems leaving the main stem
    are petioles longer than the height they leave it at): a hinge hypothesis for every leaf,
    after its petiole's start and before its blade base.

    Why: a rosette's petioles run together from the crown, and the twin's segmentation takes
    the bundle (or the longest petiole) for a main stem, so a petiole's start on it is 1-9 cm
    above where the leaf turns (twins from sampled clouds, pp-philodendron, alocasia, anthurium,
    leaves > 5 cm: mean 4.8 / 9.2 / 7.5 cm from the true attachment; the main stem's base
    2.8 / 1.7 / 2.4; the blade base, which a retry moved on to before, 13-25 cm).  It is not first:
    planned about the crown the same nine bench leaves gave one contact stop and two more
    skips (the wider arcs sweep into the neighbours' petioles).  On the stemmed presets
    (peppers, croton, chroma-belize) petioles are 1-3 cm long and start higher up their stem
    than that: no crown, their hypotheses are unchanged."""
    mains = [c for c in twin.components if c.cls == "main_stem" and c.polyline is not None
             and len(c.polyline.points) >= 2]
    if len(mains) != 1:
        return None
    main = mains[0]
    M = np.asarray(main.polyline.points, float)
    along = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(M, axis=0), axis=1))]
    side = [c for c in twin.components if c.cls == "side_stem" and c.parent == main.id
            and c.polyline is not None and len(c.polyline.points) >= 2]
    if len(side) >= 2 and 2 * sum(_rosette_petiole(M, along, c) for c in side) > len(side):
        return M[0].copy()
    return None


def _stem_chain(twin, leaf, base) -> list:
    """The side stems from the blade base toward the main stem: the first is the petiole if
    it ends at the blade base; each next one continues where the previous one starts."""
    out, cur, end = [], leaf, base
    while cur.parent is not None:
        try:
            p = twin.component(int(cur.parent))
        except KeyError:
            break
        if p.cls != "side_stem" or p.polyline is None or len(p.polyline.points) < 2 \
                or np.linalg.norm(np.asarray(p.polyline.points[-1]) - end) > PETIOLE_REACH:
            break
        out.append(p)
        cur, end = p, np.asarray(p.polyline.points[0], float)
    return out


# ---- (a) rotation alignment -------------------------------------------------------------------
def camera_direction_on_plate(reg) -> np.ndarray:
    """Unit direction, in the plate frame at angle 0, from the plate toward the camera,
    horizontal (the plate's xy plane): where q_i must point for the leaf to face the camera."""
    T_cam_tt0 = np.asarray(reg.T_cam_turntable0, float)
    R_tt0_cam = T_cam_tt0[:3, :3].T
    g = R_tt0_cam @ np.array([0.0, 0.0, -1.0])  # camera -z: from the scene toward the camera
    g[2] = 0.0
    return _unit(g)


def alignment_angle(reg, leaf: LeafModel, toward: bool = False) -> float:
    """θ* (plate angle, rad, in (-π, π]) that turns the leaf's principal axis q_i (projected on
    the plate) onto the camera's optical axis: along it (the paper: q_i aligned with the camera
    z axis, the tip pointing away from the lens, so the camera looks along the blade from its
    base) or, ``toward=True``, against it (the tip toward the lens).  ``leaf`` in W."""
    R_tt_plant = np.asarray(reg.T_turntable_plant, float)[:3, :3]
    q = R_tt_plant @ leaf.axis
    if np.hypot(q[0], q[1]) < 1e-3:
        raise PlantModelError(f"leaf {leaf.leaf_id} points straight up or down: no plate angle "
                              f"aligns it with the camera")
    g = camera_direction_on_plate(reg) * (1.0 if toward else -1.0)
    th = np.arctan2(g[1], g[0]) - np.arctan2(q[1], q[0])
    return float((th + np.pi) % (2 * np.pi) - np.pi)


def alignment_error(reg, leaf: LeafModel, angle: float, toward: bool = False) -> float:
    """Angle (rad, ≥ 0) between q_i and its aligned direction at plate ``angle``."""
    d = (angle - alignment_angle(reg, leaf, toward) + np.pi) % (2 * np.pi) - np.pi
    return float(abs(d))


def alignment_angles(reg, leaf: LeafModel, eps: float, n: int = 5,
                     toward: bool = False) -> list[float]:
    """The alignment set A_rotate sampled: θ* and ``n - 1`` more within ±``eps``, nearest first."""
    if eps < 0 or n < 1:
        raise ValueError("eps must be ≥ 0 and n ≥ 1")
    th = alignment_angle(reg, leaf, toward)
    if n == 1 or eps == 0:
        return [th]
    d = np.linspace(-eps, eps, n if n % 2 else n + 1)
    d = sorted(d, key=lambda x: (abs(x), x))[:n]
    return [float((th + x + np.pi) % (2 * np.pi) - np.pi) for x in d]


def hidden_side(leaf_W: LeafModel, T_cam_plant: np.ndarray) -> str:
    """The leaf side the camera does not see at rest: "underside" when it sees the top."""
    c_cam = np.linalg.inv(np.asarray(T_cam_plant, float))[:3, 3]  # camera centre in W
    return "underside" if leaf_W.normal @ (c_cam - leaf_W.centre) > 0 else "top"


# ---- (b) tool positioning ---------------------------------------------------------------------
@dataclass(frozen=True)
class ToolPlacement:
    """Where the ring meets the leaf: ``side`` below (lift) or above (push) the blade point
    ``offset`` m along q_i and ``across`` m along normal × q_i from the centre; ring parallel to
    the blade, tilted ``tilt`` about q_i; the transit ends ``standoff`` m off the blade.  The
    handle comes in along ``heading`` (rad about the normal from +q_i, in the blade plane: π =
    from beyond the tip, ±π/2 = from a side edge) or, ``heading`` None, from the arm's shoulder
    turned by ``yaw``."""

    side: str
    offset: float = 0.0
    yaw: float = 0.0
    tilt: float = 0.0
    standoff: float = 0.05
    across: float = 0.0
    heading: float | None = None

    def on_blade(self) -> tuple:
        """Where the ring meets the blade, and how (all but the stand-off, which only sets
        where the approach pauses): placements the leaf slipped off are avoided by this."""
        return (self.side, round(self.offset, 5), round(self.across, 5), round(self.tilt, 5),
                None if self.heading is None else round(self.heading, 4), round(self.yaw, 4))

    def to_json(self) -> dict:
        return {"side": self.side, "offset_m": self.offset, "yaw_rad": self.yaw,
                "tilt_rad": self.tilt, "standoff_m": self.standoff, "across_m": self.across,
                "heading_rad": self.heading}

    @classmethod
    def from_json(cls, d: dict) -> ToolPlacement:
        h = d.get("heading_rad")
        return cls(d["side"], float(d["offset_m"]), float(d["yaw_rad"]), float(d["tilt_rad"]),
                   float(d["standoff_m"]), float(d.get("across_m", 0.0)),
                   None if h is None else float(h))


def placement_grid(leaf: LeafModel, side: str, *, offsets=(0.0, 0.15, -0.15, 0.3),
                   yaws_deg=(0.0, 25.0, -25.0, 50.0, -50.0), tilts_deg=(0.0, 10.0, -10.0),
                   standoffs=(0.05, 0.03, 0.015)) -> list[ToolPlacement]:
    """The tool pose set searched: offsets (fractions of the leaf length, along q_i), ring yaw
    and tilt, stand-off distances; the paper's pose (centre, no tilt, 5 cm) first."""
    if side not in ("below", "above"):
        raise ValueError(f"side must be 'below' or 'above', got {side!r}")
    out = []
    for so in standoffs:
        for f in offsets:
            for t in tilts_deg:
                for y in yaws_deg:
                    out.append(ToolPlacement(side, float(f) * leaf.length, np.radians(y),
                                             np.radians(t), float(so)))
    return out


RING_CENTRE_RADIUS = 0.029  # m: the ring tube's centre line (inner 25 mm + tube 4 mm)
TUBE_RADIUS, HANDLE_RADIUS = 0.004, 0.006  # m (config/robots/ring_tool.yaml)
SUPPORT_MARGIN = 0.007  # m: ring contact this far inside the blade's outline counts as holding
#                         it (the sim lets go within 3 mm of the tip/side edges; + the twin's
#                         ~4 mm model error)


SUPPORT_TOL = 0.0015  # m: the least height difference the first-touching tube points may have


def twin_height_tol(cells: np.ndarray, heights: np.ndarray) -> float:
    """How far apart (m) two tube points' first touches may be and still share the load: twice
    the twin's height noise (the median spread of its points within one grid cell), at least
    SUPPORT_TOL.

    Why measured, not fixed: on twins from clouds sampled on the true surface the blade's
    heights are good to ~0.5 mm (drooping tips within 0.5 mm of the true ones), and the old
    fixed 3 mm called a ring held that the simulator's blade met only at its tip: in the
    inspection bench's attempts on pp-philodendron + anthurium (6 leaves each, at 8b325d5),
    7 of 17 slipped ones had support 0 at 1.5 mm and 0.5 at 3 mm, and none of 19 held ones
    fell to 0 at 1.5 mm (one did at 1 mm).  A noisier twin widens the tolerance with its noise
    (the CPU reconstruction's pepper-1 twin: 1.5 mm on 22 of 23 leaves, 3.3 mm on one)."""
    cells = np.asarray(cells)
    if len(cells) < 3:
        return SUPPORT_TOL
    order = np.argsort(cells, kind="stable")
    c, h = cells[order], np.asarray(heights, float)[order]
    starts = np.r_[0, np.nonzero(np.diff(c))[0] + 1]
    counts = np.diff(np.r_[starts, len(c)])
    many = counts >= 3
    if not many.any():
        return SUPPORT_TOL
    mean = np.add.reduceat(h, starts) / counts
    var = np.add.reduceat(h * h, starts) / counts - mean ** 2
    noise = float(np.median(np.sqrt(np.maximum(var[many], 0.0))))
    return max(SUPPORT_TOL, 2.0 * noise)


SUPPORT_CELL = 0.004  # m: ring_support's grid in the blade plane


def _blade_grid(leaf: LeafModel, cell: float):
    """The twin blade's points in its own frame — U along q_i, V across, W along the top
    normal — and their cells (iu, jv) on a grid of ``cell`` with origin (u0, v0) and nu × nv
    cells, two empty ones round the blade: ring_support's height field."""
    v_ax = np.cross(leaf.normal, leaf.axis)
    P = np.asarray(leaf.points, float) - leaf.centre
    U, V, W = P @ leaf.axis, P @ v_ax, P @ leaf.normal
    u0, v0 = U.min() - 2 * cell, V.min() - 2 * cell
    nu = int(np.ceil((U.max() - u0) / cell)) + 3
    nv = int(np.ceil((V.max() - v0) / cell)) + 3
    iu, jv = ((U - u0) / cell).astype(int), ((V - v0) / cell).astype(int)
    return U, V, W, u0, v0, nu, nv, iu, jv


class BladeHeightField:
    """The twin blade at rest as a height field on :func:`_blade_grid`'s grid, holes filled:
    the face a tool meets from ``side`` "below" (``low``: the lowest W per cell) or "above"
    (the highest, as −W), the outline ``occ``, its inside ``inner`` (``margin`` in), the tip
    zone and each row's midline — what a ring's hold on the blade is judged by
    (:func:`ring_support` at rest, plans.leaf_rest where the leaf rests on the tool)."""

    def __init__(self, leaf: LeafModel, side: str = "below", cell: float = SUPPORT_CELL,
                 margin: float = SUPPORT_MARGIN):
        from scipy import ndimage

        U, V, W, u0, v0, nu, nv, iu, jv = _blade_grid(leaf, cell)
        self.U, self.W, self.u0, self.v0, self.nu, self.nv, self.iu, self.jv = \
            U, W, u0, v0, nu, nv, iu, jv
        self.cell, self.margin = cell, margin
        occ = np.zeros((nu, nv), bool)
        occ[iu, jv] = True
        low = np.full((nu, nv), np.inf)
        np.minimum.at(low, (iu, jv), -W if side == "above" else W)  # a push meets the highest
        occ = ndimage.binary_fill_holes(ndimage.binary_closing(occ, iterations=1))
        if np.isinf(low[occ]).any():  # filled cells: the nearest measured height
            idx = ndimage.distance_transform_edt(np.isinf(low), return_distances=False,
                                                 return_indices=True)
            low = low[tuple(idx)]
        self.occ, self.low = occ, low
        self.inner = ndimage.binary_erosion(occ, iterations=max(1, int(round(margin / cell))))
        rows = np.arange(nu)[:, None]
        self.u_last = np.where(occ, rows, -1).max(0)  # the tip: the last cell along q_i per column
        self.front = self.u_last >= self.u_last.max() - int(round(0.25 * (U.max() - U.min())
                                                                  / cell))
        cols = np.arange(nv) * cell + v0 + cell / 2
        self.mid = np.array([cols[r].mean() if r.any() else 0.0 for r in occ])

    def tip_zone(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Whether cells (i, j) (in the grid) lie in the tip zone: within ``margin`` of the last
        cell of a column in the blade's front quarter."""
        return self.front[j] & (i >= self.u_last[j] - int(round(self.margin / self.cell)))


def leaf_height_tol(leaf: LeafModel, cell: float = SUPPORT_CELL) -> float:
    """:func:`twin_height_tol` of a twin leaf on ring_support's grid: one per leaf, where
    ring_support is asked for every ring pose."""
    _, _, W, _, _, _, nv, iu, jv = _blade_grid(leaf, cell)
    return twin_height_tol(iu * nv + jv, W)


def ring_support(leaf: LeafModel, offset: float, across: float = 0.0, *, side: str = "below",
                 tilt: float = 0.0, heading: float | None = None,
                 radius: float = RING_CENTRE_RADIUS,
                 margin: float = SUPPORT_MARGIN, tol: float | None = None,
                 cell: float = SUPPORT_CELL) -> float:
    """How well a ring centred ``offset`` along q_i and ``across`` sideways from the blade
    centre holds the blade, in [0, 1] (0: it would hold it only by its tip or by one side edge,
    where it slips off).

    Why: a 5–8 cm blade is about as long as the ring (58 mm across its tube); centred, the tube
    crosses the blade near its tip and base, and a blade drooping toward its tip is lifted by
    the tip.  The blade's outline and heights come from the twin's points (a grid in the blade
    plane); the tube points over the blade that meet it first (within ``tol``, the twin's
    height error (:func:`leaf_height_tol` unless given), of the first; the ring plane
    through the placement point, tilted by ``tilt`` about q_i) must include one well inside
    the outline (``margin``) — the rule a ring holds a blade by surely (a blade resting on
    both side edges is held only while the two stay level, see below).  With ``heading``
    (the handle's direction, as in :class:`ToolPlacement`) the handle counts too: it is 2 mm
    thicker than the tube, so a handle run under the blade's tip lifts it by the tip."""
    from scipy import ndimage

    bf = BladeHeightField(leaf, side, cell, margin)
    U, u0, v0, nu, nv = bf.U, bf.u0, bf.v0, bf.nu, bf.nv
    occ, low, inner = bf.occ, bf.low, bf.inner
    if tol is None:
        tol = twin_height_tol(bf.iu * nv + bf.jv, bf.W)
    k = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    du, dv = radius * np.cos(k), radius * np.sin(k)
    lift = np.zeros(len(k))  # how far a tool point stands out of the tube's surface
    if heading is not None:  # the handle: from the ring's outer edge back toward the flange
        r = np.arange(radius + HANDLE_RADIUS - TUBE_RADIUS, radius + 0.125, cell)
        du = np.r_[du, -r * np.cos(heading)]
        dv = np.r_[dv, -r * np.sin(heading)]
        lift = np.r_[lift, np.full(len(r), HANDLE_RADIUS - TUBE_RADIUS)]
        k = np.r_[k, np.zeros(len(r))]
    i = ((offset + du - u0) / cell).astype(int)
    j = ((across + dv - v0) / cell).astype(int)
    ok = (i >= 0) & (i < nu) & (j >= 0) & (j < nv)
    on = np.zeros(len(k), bool)
    on[ok] = occ[i[ok], j[ok]]
    if not on.any():
        return 0.0
    ic, jc = np.clip(i, 0, nu - 1), np.clip(j, 0, nv - 1)
    ring_w = (1.0 if side == "below" else -1.0) * dv * np.sin(tilt) + lift
    gap = np.where(on, low[ic, jc] - ring_w, np.inf)
    first = on & (gap <= gap.min() + tol)
    interior = on & inner[ic, jc]
    rows = np.arange(nu)[:, None]
    tip_zone = on & bf.tip_zone(ic, jc)
    if not (first & interior).any():  # borne by its edges only: by the tip, one side edge, or
        # both side edges — held in the simulator's rule only while both stay within 1 mm of
        # the tube, which a 0.5° registration error across a 4 cm blade already takes up: in the
        # eight-preset bench at 871bf52, 5 of 9 attempts whose twin first touch was both side
        # edges slipped (cupped croton and pepper blades narrower than the ring, pushed from
        # above), 1 of 17 whose first touch was inside the outline
        return 0.0
    # the twin's blades are nearly flat where the true ones droop toward the tip and curl at
    # the margins: a tube over the tip zone, or the handle run under the blade, is where a
    # real blade meets the tool first — held less surely
    handle_on = on & (lift > 0)
    # the handle crossing the outline at a side edge or the tip (within ``margin`` either way,
    # the base excepted: there the petiole holds the blade): the thicker rod meets a drooping
    # margin first, 2 mm before the tube, and lifts the blade by that edge (seen in the
    # simulator: a handle from the side, starting at the ring's outer edge 33 mm out, under the
    # margin of a 64 mm blade, slipped at 0.5°)
    near = ndimage.binary_dilation(occ, iterations=max(1, int(round(margin / cell))))
    rear = rows < int(round(0.25 * (U.max() - U.min()) / cell)) + 2  # the base quarter
    band = (near & ~inner) & ~rear
    ok_h = (lift > 0) & (i >= 0) & (i < nu) & (j >= 0) & (j < nv)
    handle_band = np.zeros(len(k), bool)
    handle_band[ok_h] = band[i[ok_h], j[ok_h]]
    score = min(1.0, 0.25 + (interior & (lift == 0)).sum() / 16.0)
    score -= (0.5 * bool(tip_zone.any()) + 0.5 * min(1.0, handle_on.sum() * cell / 0.02)
              + 0.5 * min(1.0, handle_band.sum() * cell / 0.008))
    return float(max(score, 0.05))


TIPWARD_PENALTY = 5.0  # rank_placements' score per unit of offset (× length) beyond +0.1 L
TILT_PENALTY = 2.5  # … per 10° of ring tilt about q_i


@dataclass
class RankedPlacement:
    placement: ToolPlacement
    score: float
    support: float
    free: float  # m from the wrist (flange and forearm points) to the nearest plant point


def placement_set(leaf: LeafModel, side: str, *,
                  offsets=(0.0, -0.1, 0.1, -0.2, 0.2, -0.3, 0.3),
                  across=(0.0, -0.2, 0.2), headings_deg=tuple(range(0, 360, 30)),
                  tilts_deg=(0.0, 10.0, -10.0), standoffs=(0.03, 0.05, 0.015)
                  ) -> list[ToolPlacement]:
    """Ring poses under (or over) the blade: offsets along q_i and across it (fractions of the
    length and of the width), the handle coming in from every side of the blade (``heading``,
    the tip and the side edges included, not only from the shoulder), tilts about q_i and
    stand-offs."""
    if side not in ("below", "above"):
        raise ValueError(f"side must be 'below' or 'above', got {side!r}")
    v_ax = np.cross(leaf.normal, leaf.axis)
    width = float(np.ptp((np.asarray(leaf.points) - leaf.centre) @ v_ax))
    out = []
    for so in standoffs:
        for f in offsets:
            for g in across:
                for t in tilts_deg:
                    for h in headings_deg:
                        out.append(ToolPlacement(side, float(f) * leaf.length, 0.0,
                                                 np.radians(t), float(so), float(g) * width,
                                                 float(np.radians(h))))
    return out


def _box_grid(lo, hi) -> np.ndarray:
    """5 × 5 × 5 points through a stem's or the pot's box: denser than its corners, for
    distance scores."""
    c, h = (lo + hi) / 2, (hi - lo) / 2
    g = np.linspace(-1, 1, 5)
    return c + np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3) * h


def _plant_points_but(world: CollisionWorld, touch: frozenset) -> np.ndarray:
    """Points on every plant obstacle the tool may not touch — for cheap distance scores."""
    return world.plant_points(skip={o for _, o in touch}, box_points=_box_grid)


def rank_placements(ctx: PlanningContext, leaf_world: LeafModel, placements,
                    touch: frozenset, manip: Manipulation | None = None
                    ) -> list[RankedPlacement]:
    """The placements whose tool alone is free at every pose of the sequence (contact, near,
    stand-off, the slide-in, backed off; the press if ``manip`` is given), best first.

    Score (cheap, no IK): how far the wrist stays from the plant (a handle coming in from the
    blade's free side), how well the ring holds the blade (:func:`ring_support`), the handle
    pointing away from the shoulder (reachable without wrapping the arm round), a mild
    preference for the paper's pose (centre), a strong one against the ring more than 0.1 of
    the length toward the tip (the true blade droops and narrows there and creeps along the
    ring as it turns: in offline strokes of these poses through the simulator's leaf
    mechanics, rings at +0.2/+0.3 L slipped off the tip about twice as often as at
    0/+0.1 L) and strong ones for no tilt and no sideways offset (a ring tilted about q_i, or
    off the midline, touches one side edge first and the blade slides off it).

    The tipward and tilt penalties are sized against the coverage the policy adds to this
    score (plans.inspection_policy: PolicySettings.view_weight = 4 per unit of coverage with
    the tool in view): a ring at +0.3 L costs what 0.27 coverage is worth, a 10° tilt what
    0.6 is.  With the old 2.0 and 1.0 the view term bought them — the held tool hides less
    of the blade there — and in the bench (pp-philodendron + anthurium × 6) all 4 tilted
    attempts slipped (true coverage 0), as did anthurium leaf 20's three at +0.3 L."""
    from scipy.spatial import cKDTree

    pts = _plant_points_but(ctx.local, touch)
    tree = cKDTree(pts) if len(pts) else None
    sh = ctx.shoulder()
    T_fl = np.linalg.inv(ctx.scene.robot.tool["T_flange_tcp"])
    support_cache: dict = {}
    tol = leaf_height_tol(leaf_world)
    v_ax = np.cross(leaf_world.normal, leaf_world.axis)
    width = max(float(np.ptp((np.asarray(leaf_world.points) - leaf_world.centre) @ v_ax)), 1e-3)
    out = []
    for pl in placements:
        toward = leaf_world.centre - sh
        toward[2] = 0.0
        T_c = contact_pose(leaf_world, pl, toward)
        T_near = offset_pose(T_c, pl.side, ctx.near)
        T_std = offset_pose(T_c, pl.side, max(pl.standoff, ctx.near))
        x = T_std[:3, 0]
        local = [T_c, T_near, T_std]
        for s in (0.25, 0.5, 0.75):  # along the slide-in from the shortest back-off
            T = T_std.copy()
            T[:3, 3] -= s * min(ctx.backoffs) * x
            local.append(T)
        if manip is not None:
            local += manip.poses(leaf_world, T_c, pl.offset, n=3)
        if any(tool_blocked(ctx, T, touch) for T in local):
            continue
        T_pre = T_std.copy()
        T_pre[:3, 3] -= min(ctx.backoffs) * x
        if tool_blocked(ctx, T_pre, far=True):
            continue
        v_ax0 = np.cross(leaf_world.normal, leaf_world.axis)
        head = float(np.arctan2(x @ v_ax0, x @ leaf_world.axis))
        key = (round(pl.offset, 5), round(pl.across, 5), pl.side, round(pl.tilt, 5),
               round(head, 4))
        if key not in support_cache:
            support_cache[key] = ring_support(leaf_world, pl.offset, pl.across, side=pl.side,
                                              tilt=pl.tilt, heading=head, tol=tol)
        sup = support_cache[key]
        wrist = []
        for T in (T_c, T_std, T_pre):
            F = T @ T_fl
            wrist += [F[:3, 3], F[:3, 3] - 0.08 * x]
        free = float(tree.query(np.array(wrist))[0].min()) if tree is not None else 1.0
        d = x.copy()
        d[2] = 0.0
        tw = toward / max(np.linalg.norm(toward), 1e-9)
        reach = float(d @ tw / max(np.linalg.norm(d), 1e-9))
        f = pl.offset / max(leaf_world.length, 1e-3)
        score = (min(free, 0.08) / 0.08 + 1.0 * sup + 0.4 * reach
                 - 0.3 * abs(f) - TIPWARD_PENALTY * max(0.0, f - 0.1)
                 - TILT_PENALTY * abs(pl.tilt) / np.radians(10.0)
                 - 3.0 * abs(pl.across) / width)
        out.append(RankedPlacement(pl, float(score), sup, free))
    out.sort(key=lambda r: (r.support <= 0, -r.score))  # held ones first, then by score
    return out


def contact_pose(leaf_world: LeafModel, placement: ToolPlacement, toward) -> np.ndarray:
    """TCP pose with the ring's plane on the blade at the placement's point (world frame);
    ``toward`` (the shoulder-to-leaf direction) is used when the placement has no heading."""
    v = np.cross(leaf_world.normal, leaf_world.axis)
    p = leaf_world.centre + placement.offset * leaf_world.axis + placement.across * v
    yaw = placement.yaw
    if placement.heading is not None:
        toward, yaw = np.cos(placement.heading) * leaf_world.axis + \
            np.sin(placement.heading) * v, 0.0
    return leaf_tool_pose(p, leaf_world.normal, 0.0, toward, yaw,
                          tilt=placement.tilt, tilt_axis=leaf_world.axis)


def offset_pose(T_contact: np.ndarray, side: str, distance: float) -> np.ndarray:
    """``T_contact`` moved ``distance`` m off the blade, to the placement's side."""
    T = np.array(T_contact, float)
    T[:3, 3] += (-1.0 if side == "below" else 1.0) * distance * T[:3, 2]
    return T


# ---- (c) manipulation ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Manipulation:
    """Lift (from below) or push (from above): the contact point travels ``d`` m while the tool
    turns ``phi`` rad about the leaf's hinge axis.  ``path`` "arc": the contact point circles the
    estimated hinge, so the ring stays under the same blade point (ours); "line": straight up or
    down (the paper's x_lift / x_push)."""

    kind: str
    d: float
    phi: float
    path: str = "arc"

    def __post_init__(self):
        if self.kind not in SIDES:
            raise ValueError(f"manipulation must be 'lift' or 'push', got {self.kind!r}")
        if self.path not in ("arc", "line"):
            raise ValueError(f"manipulation path must be 'arc' or 'line', got {self.path!r}")
        if not self.d > 0:
            raise ValueError(f"lift/push distance must be positive, got {self.d}")

    @property
    def sign(self) -> float:
        return 1.0 if self.kind == "lift" else -1.0

    def leaf_angle(self, leaf: LeafModel, offset: float) -> float:
        """How far the leaf turns about its hinge (rad, + = tip toward +normal) when the blade
        point ``offset`` along q_i follows the tool (the arc's angle; for a line, the angle at
        which the hinge circle through that point is left behind by the chord)."""
        r = max(leaf.lever(offset), 1e-3)
        if self.path == "arc":
            return self.sign * 2.0 * np.arcsin(min(1.0, self.d / (2.0 * r)))
        p0 = leaf.centre + offset * leaf.axis
        p1 = p0 + self.sign * self.d * np.array([0.0, 0.0, 1.0])
        a = leaf.hinge_axis
        v0, v1 = p0 - leaf.hinge, p1 - leaf.hinge
        v0, v1 = v0 - (v0 @ a) * a, v1 - (v1 @ a) * a
        return float(np.arctan2(np.cross(v0, v1) @ a, v0 @ v1))

    def poses(self, leaf_world: LeafModel, T_contact: np.ndarray, offset: float,
              n: int = 6) -> list[np.ndarray]:
        """TCP poses after the contact one, ``n`` of them (world frame)."""
        a = leaf_world.hinge_axis
        out = []
        beta = self.leaf_angle(leaf_world, offset)
        for k in range(1, n + 1):
            s = k / n
            T = np.array(T_contact, float)
            R_tool = rotation(a, self.sign * s * self.phi)
            T[:3, :3] = R_tool @ T_contact[:3, :3]
            if self.path == "arc":
                Rb = rotation(a, s * beta)
                T[:3, 3] = leaf_world.hinge + Rb @ (T_contact[:3, 3] - leaf_world.hinge)
            else:
                T[:3, 3] = T_contact[:3, 3] + self.sign * s * self.d * np.array([0, 0, 1.0])
            out.append(T)
        return out

    def to_json(self) -> dict:
        return {"kind": self.kind, "d_m": self.d, "phi_rad": self.phi, "path": self.path}

    @classmethod
    def from_json(cls, d: dict) -> Manipulation:
        return cls(d["kind"], float(d["d_m"]), float(d["phi_rad"]), d.get("path", "arc"))


def ring_side(leaf: LeafModel, kind: str, offset: float, across: float = 0.0) -> str:
    """The side the ring must come from to turn the leaf the way ``kind`` means (lift: +β,
    the tip toward the top normal; push: −β), with the ring at that blade point: the side the
    point moves away from (:meth:`LeafModel.normal_rate`).  The paper's rule — below for a lift,
    above for a push — is the case of a hinge behind the point."""
    if kind not in SIDES:
        raise ValueError(f"manipulation must be 'lift' or 'push', got {kind!r}")
    rate = leaf.normal_rate(offset, across) * (1.0 if kind == "lift" else -1.0)
    return "below" if rate >= 0 else "above"


def push_ratio(leaf: LeafModel, offset: float, across: float = 0.0) -> float:
    """|normal rate| / lever at a blade point, in [0, 1]: the share of the point's motion about
    the hinge that is along the blade normal — what the ring can push; the rest it slides along
    the blade (the true blade then creeps along the ring toward its tip or base)."""
    return abs(leaf.normal_rate(offset, across)) / max(leaf.lever(offset, across), 1e-9)


def paper_distance(length: float) -> float:
    """The paper's d: 65 % to 90 % of the longest box extent, growing with the leaf (5 cm → 65 %,
    ≥ 15 cm → 90 %)."""
    f = 0.65 + 0.25 * float(np.clip((length - 0.05) / 0.10, 0.0, 1.0))
    return f * length


# ---- plans --------------------------------------------------------------------------------------
@dataclass
class PlanningContext:
    """The planner's pieces at the inspection site (world frame), built once.

    Two clearances: the transit (park → backed off from the leaf) is planned in ``scene``
    (the site's margin, 10 mm); the short straight moves at the target — slide in, press,
    release, retreat — and the tool poses there are checked in ``near_scene``, the same
    obstacles with a smaller margin (the twin's model error near the target, see
    plans.inspection_policy.PolicySettings.near_clearance), the ring allowed on the target
    blade and its petiole only.  Without ``near_scene`` everything uses ``scene``."""

    scene: CollisionWorld  # the planner's collision world (not the simulator's)
    planner: JointPlanner
    ik: IKSolver
    limits: JointLimits
    T_world_base: np.ndarray
    timing: TimingSettings | None = None
    near: float = 0.01  # m off the blade where the straight approach ends, before contact
    goal_tries: int = 6
    stats: dict = field(default_factory=dict)
    near_scene: CollisionWorld | None = None
    backoffs: tuple[float, ...] = (0.10, 0.06)  # m the transit ends back along the handle

    @property
    def local(self) -> CollisionWorld:
        """The world of the moves at the target (``near_scene`` if given)."""
        return self.near_scene if self.near_scene is not None else self.scene

    def shoulder(self) -> np.ndarray:
        return self.scene.robot.fk(np.zeros(7), "link_2_r")[:3, 3]


def _count(ctx: PlanningContext, key: str) -> None:
    ctx.stats[key] = ctx.stats.get(key, 0) + 1


def tool_blocked(ctx: PlanningContext, T_tcp: np.ndarray, allowed=frozenset(),
                 far: bool = False) -> list:
    """The first thing the ring alone touches at ``T_tcp`` (cheap: no IK), in the target's
    world (or, ``far``, the transit's); [] when free."""
    return (ctx.scene if far else ctx.local).tool_collisions(T_tcp, allowed, first=True)


@dataclass
class Reach:
    """How the arm gets to one placement: the transit's goal ``q_goal`` (backed off along the
    handle), the straight line from there to just off the blade, the poses; ``joint`` (the
    transit from ``q_start``) is planned last, only once the rest of the sequence works."""

    placement: ToolPlacement
    T_c: np.ndarray
    T_near: np.ndarray
    q_goal: np.ndarray
    line: np.ndarray | None
    q_start: np.ndarray | None = None
    joint: object | None = None

    @property
    def q_near(self) -> np.ndarray:
        return self.line[-1] if self.line is not None else self.q_goal


@dataclass
class ReachCache:
    """Reaches (and failures) per placement for one plate angle: the transit, IK and slide-in
    do not depend on the lift angle or φ, so candidates at the same θ share them."""

    reach: dict = field(default_factory=dict)
    failed: dict = field(default_factory=dict)


def placement_poses(ctx: PlanningContext, leaf_world: LeafModel, placement: ToolPlacement,
                    touch: frozenset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T_contact, T_near, T_standoff) of a placement, the ring alone checked free at each
    (GoalInCollisionError naming what it would touch)."""
    toward = leaf_world.centre - ctx.shoulder()
    toward[2] = 0.0
    T_c = contact_pose(leaf_world, placement, toward)
    T_near = offset_pose(T_c, placement.side, ctx.near)
    T_std = offset_pose(T_c, placement.side, max(placement.standoff, ctx.near))
    for T in (T_std, T_near, T_c):
        hits = tool_blocked(ctx, T, touch)
        if hits:
            _count(ctx, "tool_blocked")
            _count(ctx, f"blocked_by_{hits[0].obstacle.split('#')[0]}")
            raise GoalInCollisionError(f"the ring would touch {hits[0].obstacle} ("
                                       f"{placement.side}, offset {placement.offset:.3f} m)")
    return T_c, T_near, T_std


def reach_local(ctx: PlanningContext, leaf_world: LeafModel, placement: ToolPlacement,
                q_seed, touch: frozenset) -> Reach:
    """Everything of :class:`Reach` except the transit, or a typed PlanningError.  Cheap
    checks first: the tool alone at every pose, then IK, then the straight lines."""
    T_c, T_near, T_std = placement_poses(ctx, leaf_world, placement, touch)
    local, step = ctx.local, ctx.planner.settings.step
    q_std = goal_configuration(local, ctx.ik, T_std, q_seed, touch, ctx.goal_tries)
    line_in = None
    for back in ctx.backoffs:
        T_pre = T_std.copy()
        T_pre[:3, 3] -= back * T_std[:3, 0]
        if tool_blocked(ctx, T_pre, far=True):
            continue
        try:
            q_pre = ctx.ik.solve(T_pre, q_std, restarts=4,
                                 accept=lambda q: ctx.scene.is_valid(q)).q
            line_in = cartesian_path(local, ctx.ik, q_pre, T_std, allowed=touch,
                                     check_step=step)
            break
        except PlanningError:
            continue
    if line_in is None and not ctx.scene.is_valid(q_std):
        raise GoalInCollisionError("the stand-off pose is within the transit's clearance and "
                                   "no straight line slides in to it")
    q_goal = line_in[0] if line_in is not None else q_std
    if placement.standoff > ctx.near + 1e-4:
        q_from = line_in[-1] if line_in is not None else q_std
        near = cartesian_path(local, ctx.ik, q_from, T_near, allowed=touch, check_step=step)
        line = near if line_in is None else np.vstack([line_in, near[1:]])
    else:
        line = line_in
    return Reach(placement, T_c, T_near, np.asarray(q_goal, float), line)


def reach_placement(ctx: PlanningContext, leaf_world: LeafModel, placement: ToolPlacement,
                    q_start, touch: frozenset):
    """(transit path, straight tool line to the near pose, T_near, T_contact) for one
    placement, or a typed PlanningError saying why not.  The transit ends backed off along the
    handle (out of the canopy) and slides in along it, parallel to the blade, when it can."""
    r = reach_local(ctx, leaf_world, placement, q_start, touch)
    joint = ctx.planner.plan(q_start, r.q_goal)
    return joint, r.line, r.T_near, r.T_c


def press_tool_check(ctx: PlanningContext, T_c, manip: Manipulation, leaf_world: LeafModel,
                     offset: float, touch: frozenset) -> list[np.ndarray]:
    """The manipulation's TCP poses, the ring alone checked at each (no IK for a press it
    cannot make); CartesianPathError naming what it would touch."""
    poses = manip.poses(leaf_world, T_c, offset)
    for T in poses:
        hits = tool_blocked(ctx, T, touch)
        if hits:
            _count(ctx, "press_tool_blocked")
            raise CartesianPathError(f"the ring would touch {hits[0].obstacle} during the "
                                     f"{manip.kind}")
    return poses


def press_path(ctx: PlanningContext, q_near, T_c, manip: Manipulation, leaf_world: LeafModel,
               offset: float, touch: frozenset) -> np.ndarray:
    """Joint waypoints: near → contact → the manipulation's poses, touching the target only."""
    poses = press_tool_check(ctx, T_c, manip, leaf_world, offset, touch)
    local, step = ctx.local, ctx.planner.settings.step
    parts = [cartesian_path(local, ctx.ik, q_near, T_c, allowed=touch, check_step=step)]
    for T in poses:
        parts.append(cartesian_path(local, ctx.ik, parts[-1][-1], T, allowed=touch,
                                    check_step=step)[1:])
    return np.vstack(parts)


def build_plan(ctx: PlanningContext, leaf_world: LeafModel, joint, line, press: np.ndarray,
               touch: frozenset, manip: Manipulation, q_park, meta: dict) -> Plan:
    """Transit → approach → lift/push → release → retreat → park, every segment timed and its
    timed trajectory re-checked under its own contact rule and clearance (the joint moves in
    the transit's world, the straight ones at the target in its own).  The way back is the
    way in reversed (already checked); park is planned if it differs from the start."""
    way_in = joint.waypoints
    release = press[::-1].copy()
    retreat = None if line is None else line[::-1].copy()
    back = way_in[::-1].copy()
    if not np.allclose(back[-1], q_park, atol=1e-6):
        back = ctx.planner.plan(back[0], q_park).waypoints
    press_name, release_name = ("lift", "lower") if manip.kind == "lift" else ("push", "release")
    far, local = ctx.scene, ctx.local
    pieces = [("transit", "joint", frozenset(), way_in, far)]
    if line is not None:  # sliding in under/over the blade may brush the target leaf
        pieces.append(("approach", "cartesian", touch, line, local))
    pieces += [(press_name, "cartesian", touch, press, local),
               (release_name, "cartesian", touch, release, local)]
    if retreat is not None:
        pieces.append(("retreat", "cartesian", touch, retreat, local))
    pieces.append(("park", "joint", frozenset(), back, far))
    pts = ctx.scene.plant_points()
    segs = []
    for name, kind, allowed, path, world in pieces:
        if len(path) < 2 or np.allclose(path[0], path[-1], atol=1e-9) and len(path) == 2:
            continue
        traj = timed_and_checked(world, path, ctx.limits, allowed, pts, ctx.timing,
                                 ctx.planner.settings.step)
        segs.append(PlanSegment(name, kind, allowed, path, traj,
                                checks={"collision_free_step_m": ctx.planner.settings.step,
                                        "clearance_m": world.clearance, "limits": True}))
    return Plan(ctx.scene.robot.joint_names, segs, ctx.limits, world_digest(ctx.scene),
                checks={"planner": joint.planner, "planning_time_s": joint.planning_time,
                        "transit_clearance_m": far.clearance,
                        "at_target_clearance_m": local.clearance},
                meta=meta)


def target_contacts(world: CollisionWorld, leaf: LeafModel) -> frozenset:
    """(tool link, obstacle) pairs the ring may touch at the target: its blade and petiole."""
    names = {f"leaf-{leaf.leaf_id}"}
    if leaf.petiole is not None:
        stem = f"stem-{leaf.petiole}"
        names |= {o.name for o in world.obstacles
                  if o.name == stem or o.name.startswith(stem + "#")}
    return frozenset((link, n) for link in world.robot.tool_links for n in names)


def plan_primitives(ctx: PlanningContext, leaf_world: LeafModel, placements, manip: Manipulation,
                    q_start, q_park, *, meta: dict | None = None,
                    max_placements: int | None = None,
                    cache: ReachCache | None = None) -> tuple[Plan, ToolPlacement]:
    """The first placement (in the given order) from which the whole sequence plans.

    Per placement, cheapest first: the tool alone, IK, the straight lines in, the press; the
    joint-space transit last.  ``cache`` (one per plate angle) keeps reaches and failures
    between calls.  Raises the most telling PlanningError when none plans (no free goal, no
    path, a straight line blocked)."""
    touch = target_contacts(ctx.scene, leaf_world)
    q_start = np.asarray(q_start, float)
    errors: list[PlanningError] = []
    tried = 0
    for pl in placements:
        if max_placements is not None and tried >= max_placements:
            break
        if cache is not None and pl in cache.failed:
            errors.append(cache.failed[pl])
            continue
        r = cache.reach.get(pl) if cache is not None else None
        try:  # the cheapest checks first: the ring alone at the placement and in its sweep
            T_c = placement_poses(ctx, leaf_world, pl, touch)[0]
            press_tool_check(ctx, T_c, manip, leaf_world, pl.offset, touch)
        except PlanningError as e:
            errors.append(e)
            if cache is not None and isinstance(e, GoalInCollisionError):
                cache.failed[pl] = e
            continue
        if r is None:
            try:
                r = reach_local(ctx, leaf_world, pl, q_start, touch)
            except GoalInCollisionError as e:
                errors.append(e)
                if cache is not None:
                    cache.failed[pl] = e
                if "ring would touch" not in str(e):
                    tried += 1
                continue
            except PlanningError as e:
                tried += 1
                errors.append(e)
                if cache is not None:
                    cache.failed[pl] = e
                continue
            if cache is not None:
                cache.reach[pl] = r
        tried += 1
        try:
            press = press_path(ctx, r.q_near, r.T_c, manip, leaf_world, pl.offset, touch)
        except PlanningError as e:
            _count(ctx, "press_failed")
            errors.append(e)
            continue
        if r.joint is None or r.q_start is None or not np.allclose(r.q_start, q_start):
            try:
                r.joint, r.q_start = ctx.planner.plan(q_start, r.q_goal), q_start
            except PlanningError as e:
                _count(ctx, "transit_failed")
                errors.append(e)
                if cache is not None:
                    cache.failed[pl] = e
                    cache.reach.pop(pl, None)
                continue
        try:
            m = dict(meta or {}, leaf_id=int(leaf_world.leaf_id), side=pl.side,
                     placement=pl.to_json(), manipulation=manip.to_json())
            return build_plan(ctx, leaf_world, r.joint, r.line, press, touch, manip, q_park,
                              m), pl
        except PlanningError as e:
            _count(ctx, "timing_failed")
            errors.append(e)
    if not errors:
        raise GoalInCollisionError("no tool placement to try")
    for kind in (CartesianPathError, NoPathError, UnreachableError, GoalInCollisionError,
                 PlanningError):
        first = next((e for e in errors if type(e) is kind), None)
        if first is not None:
            raise type(first)(f"{len(errors)} placement(s) failed; e.g. {first}")
    raise errors[0]
