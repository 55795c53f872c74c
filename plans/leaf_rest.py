"""Where a leaf comes to rest against the held tool: the turn about its hinge at which the twin
blade just touches the ring (or handle) from the side the tool pushes it.

Why: the coverage prediction turned the twin leaf by the planned β, while the leaf itself
springs back against the tool wherever the tool is — and with the hinge estimated a centimetre
off, or a blade narrower than the ring's hole (the blade then passes through the hole in the
twin, "straddled" by the ring), the two differ.  Measured on the inspection bench's leaves
(``/tmp`` diagnostics, truth read there only): pepper-1 leaf 101 planned −30° and −45° turned
−40° and −58°; the twin prediction at β put the ring's centre on the blade with 0–7 of its 64
tube points within 6 mm of it (the blade through the hole: the tool hid 0.04–0.06 of the hidden
side, predicted coverage 0.95), while the true blade rested under the tube (13 points touching)
and the tool hid 0.47 (true coverage 0.53).  Turning the same twin leaf by the true angle about
its estimated hinge gave 0.70–0.74; about the true hinge 0.53 — so the turn is the larger part
of that error, and the tool's pose, which the plan fixes, tells it.  On the eight-preset
inspection bench (7cef336, 27 motions that moved the leaf) the coverage predicted at the
resting turn was within 0.10 of the truth at the median (0.25 at β before), but the resting
turn itself was 14° off on average against β's 6.6°, mostly too far: the twin's hinge (its
petiole's start) lies nearer the blade than the true attachment (pepper-3 leaf 104: 2.3 cm), so
its lever is short and the tube's last millimetres turn it further.

Model (the rigid hinged leaf of the prediction, quasi-static): the blade is the twin's points as
a height field over the blade plane (4 mm cells, holes filled); the tool is its tube's centre
line (64 points, clearance the tube radius) and the handle's axis (clearance its radius).  The
leaf is followed along the press, as the simulator's mechanics does: at each tool pose (3 mm of
tool motion apart) its turn δ moves on in the pushed direction until every tool point over the
blade's outline is on the tool's side of it, clear by its radius, or — where the tool lets it —
back toward rest until the tool stops it; the last one is bisected.  (Searched from rest alone,
a tool that had carried the blade past where its outline lies at rest found it free: turn 0;
bench, alocasia leaf 102: 0.00 predicted and measured, 0.95 true.)  The points then bearing
on the blade tell whether the tool holds it there (:class:`RestingContact`): the inspection
policy plans poses that hold it first — ring_support judges the ring at rest only, and a blade
that turns and slides along the ring can end up borne by its tip or one edge, where it slips.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CELL = 0.004  # m: the blade's height-field grid
STEP = np.radians(1.0)  # the grid the leaf's turn moves on as it follows the tool
MAX_TURN = np.radians(90.0)
TOL = 0.0005  # m: a tool point this deep in the blade still counts as touching it
PATH_STEP = 0.003  # m: the most a tool point moves between two poses the leaf is followed at


def tool_points(T_tcp: np.ndarray, tool_cfg: dict | None = None, n_ring: int = 64,
                spacing: float = 0.004) -> tuple[np.ndarray, np.ndarray]:
    """The ring's tube centre line and the handle's axis at TCP pose ``T_tcp`` (same frame as
    the result), and each point's clearance radius (config/robots/ring_tool.yaml)."""
    if tool_cfg is None:
        from drivers.ring_tool import load_ring_tool_config

        tool_cfg = load_ring_tool_config()
    rt = float(tool_cfg["ring"]["tube_radius"])
    rc = float(tool_cfg["ring"]["inner_radius"]) + rt
    rh, length = float(tool_cfg["handle"]["radius"]), float(tool_cfg["handle"]["length"])
    k = np.linspace(0.0, 2.0 * np.pi, n_ring, endpoint=False)
    ring = np.stack([rc * np.cos(k), rc * np.sin(k), 0.0 * k], 1)
    x = -np.arange(rc + rt, rc + rt + length + 1e-9, spacing)
    handle = np.stack([x, 0.0 * x, 0.0 * x], 1)
    return (_placed(np.vstack([ring, handle]), T_tcp),
            np.r_[np.full(len(ring), rt), np.full(len(handle), rh)])


def _rotate(P: np.ndarray, hinge: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Points ``P`` turned by ``angle`` about the axis through ``hinge``."""
    from plans.primitives import rotation

    return hinge + (P - hinge) @ rotation(axis, angle).T


@dataclass(frozen=True)
class RestingContact:
    """Where the leaf rests on the held tool: its turn (rad; None past the search) and whether
    the tool holds it there — the rule :func:`plans.primitives.ring_support` applies at rest:
    a tool point that bears on the blade well inside its outline, or points on both sides of
    its midline away from the tip.  A blade borne only by its tip or one side edge slips off
    the ring (the simulator's leaf mechanics and the bench's slips read the same)."""

    turn: float | None
    held: bool
    bearing: int = 0  # tool points bearing on the blade there


def resting_contact(leaf, T_tcp: np.ndarray, kind: str, *, side: str | None = None,
                    T_start: np.ndarray | None = None, path=(), tool_cfg: dict | None = None,
                    max_turn: float = MAX_TURN, tol: float | None = None) -> RestingContact:
    """The turn (rad, + lifts the tip toward the top normal) at which twin leaf ``leaf`` (a
    :class:`plans.primitives.LeafModel`, its hinge the hypothesis planned under) rests against
    the tool held at ``T_tcp`` (same frame), turned by a ``kind`` "lift" (+) or "push" (−)
    from the blade's ``side`` "below" or "above" (default the paper's: below for a lift, above
    for a push; :func:`plans.primitives.ring_side` gives the other where the hinge projects
    tipward of the ring, and a lift then comes from above), and whether the tool holds it
    there (points within ``tol`` of the nearest bear on it; default the twin's height noise,
    plans.primitives.leaf_height_tol).
    ``T_start``: a tool pose on the way in (the stand-off), where every tool point over the
    blade is on the side it pushes from — a point then on the far side (the handle over a
    blade the ring lifts) never pushes it and is left out.  ``path``: the tool's poses from
    the press's start up to ``T_tcp``; the leaf is followed along them (pushed where the tool
    goes into it, springing back toward rest where the tool lets it), so a tool that carried
    the blade past where its outline lies at rest still holds it.  Turn 0.0, not held: the
    tool does not reach the blade; None: no turn up to ``max_turn`` clears the tool (it holds
    the blade through itself, or would turn it further than that)."""
    if kind not in ("lift", "push"):
        raise ValueError(f"kind must be 'lift' or 'push', got {kind!r}")
    from plans.primitives import twin_height_tol

    if side is None:
        side = "below" if kind == "lift" else "above"
    if side not in ("below", "above"):
        raise ValueError(f"side must be 'below' or 'above', got {side!r}")
    sgn = 1.0 if kind == "lift" else -1.0  # the turn's sign
    field = _BladeField(leaf, side)
    P_tool, rad = tool_points(np.eye(4), tool_cfg)
    keep = np.ones(len(P_tool), bool)
    if T_start is not None:
        over, gap = field.clearance(_placed(P_tool, T_start), rad)
        keep[np.nonzero(over)[0][gap < -rad[over]]] = False
    P_tool, rad = P_tool[keep], rad[keep]
    follow = _Follower(field, rad, np.asarray(leaf.hinge, float),
                       np.asarray(leaf.hinge_axis, float), sgn, max_turn)
    d = 0.0
    for T in _subdivided([*path, T_tcp], P_tool):
        d = follow.settle(_placed(P_tool, T), d)
        if d is None:
            return RestingContact(None, False)
    P = _placed(P_tool, T_tcp)
    d = follow.refine(P, d)
    Q = _rotate(P, follow.hinge, follow.axis, -d)
    over, gap = field.clearance(Q, rad)
    if not over.any():  # none over the blade: it is free of the tool there
        return RestingContact(float(d), False)
    if tol is None:  # the twin's height noise (primitives.leaf_height_tol), its grid
        f = field.f
        tol = twin_height_tol(f.iu * f.nv + f.jv, f.W)
    if d == 0.0 and gap.min() > tol:  # over the blade but off it: the leaf stays at rest
        return RestingContact(0.0, False)
    bear = np.nonzero(over)[0][gap <= gap.min() + tol]
    return RestingContact(float(d), field.holds(Q[bear]), len(bear))


def _placed(P_tool: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Tool-frame points ``P_tool`` at TCP pose ``T``."""
    T = np.asarray(T, float)
    return P_tool @ T[:3, :3].T + T[:3, 3]


def _subdivided(poses: list, P_tool: np.ndarray, step: float = PATH_STEP) -> list:
    """``poses`` with poses between them so that no tool point moves more than ``step``
    between two: the leaf follows the tool only while the tool stays in contact with it."""
    from plans.cartesian import interpolate_pose

    out = [np.asarray(poses[0], float)]
    for T in poses[1:]:
        T = np.asarray(T, float)
        move = np.linalg.norm(_placed(P_tool, T) - _placed(P_tool, out[-1]), axis=1).max()
        n = max(1, int(np.ceil(move / step)))
        out.extend(interpolate_pose(out[-1], T, k / n) for k in range(1, n))
        out.append(T)
    return out


class _Follower:
    """The quasi-static leaf of the simulator's model and of the prediction: at every tool pose
    it takes the turn nearest rest it can reach from where it was without going through the
    tool."""

    def __init__(self, field, rad, hinge, axis, sgn, max_turn):
        self.field, self.rad, self.hinge, self.axis = field, rad, hinge, axis
        self.sgn, self.max_turn = sgn, max_turn

    def clear(self, P: np.ndarray, d: float) -> bool:
        """Whether every tool point over the blade turned by ``d`` is on the tool's side."""
        return bool((self.field.clearance(_rotate(P, self.hinge, self.axis, -d),
                                          self.rad)[1] >= -TOL).all())

    def settle(self, P: np.ndarray, d: float) -> float | None:
        """The turn the leaf at ``d`` takes against tool points ``P``, on the ``STEP`` grid
        (None: pushed past ``max_turn``)."""
        if not self.clear(P, d):  # pushed on
            while abs(d) <= self.max_turn + 1e-9:
                d = self.sgn * (round(abs(d) / STEP) + 1) * STEP
                if abs(d) <= self.max_turn + 1e-9 and self.clear(P, d):
                    return d
            return None
        while d != 0.0:  # springs back until the tool stops it
            back = self.sgn * max(0.0, abs(d) - STEP)
            if not self.clear(P, back):
                return d
            d = back
        return 0.0

    def refine(self, P: np.ndarray, d: float, n: int = 5) -> float:
        """``d`` (clear, on the grid) moved toward rest by bisection to within STEP / 2^n of
        where the tool stops the leaf."""
        if d == 0.0:
            return 0.0
        clear, blocked = d, self.sgn * max(0.0, abs(d) - STEP)
        if self.clear(P, blocked):
            return blocked
        for _ in range(n):
            mid = 0.5 * (clear + blocked)
            if self.clear(P, mid):
                clear = mid
            else:
                blocked = mid
        return clear


def resting_turn(leaf, T_tcp: np.ndarray, kind: str, **kw) -> float | None:
    """:func:`resting_contact`'s turn alone."""
    return resting_contact(leaf, T_tcp, kind, **kw).turn


class _BladeField:
    """The twin blade at rest as the tool meets it (plans.primitives.BladeHeightField ``f``,
    the grid ring_support judges a hold on), in the leaf's rest frame."""

    def __init__(self, leaf, side: str):
        from plans.primitives import BladeHeightField

        self.f = BladeHeightField(leaf, side, CELL)
        self.sgn = 1.0 if side == "below" else -1.0  # the tool on the −normal side: below
        self.centre = np.asarray(leaf.centre, float)
        self.frame = np.stack([leaf.axis, np.cross(leaf.normal, leaf.axis), leaf.normal], 1)

    def clearance(self, P: np.ndarray, rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(which points lie over the blade's outline, their clearance from its face on the
        tool's side less their radius, m; < 0: in the blade) for points ``P`` in the leaf's
        rest frame's parent frame."""
        f, Q = self.f, (P - self.centre) @ self.frame
        i = np.floor((Q[:, 0] - f.u0) / CELL).astype(int)
        k = np.floor((Q[:, 1] - f.v0) / CELL).astype(int)
        over = (i >= 0) & (i < f.nu) & (k >= 0) & (k < f.nv)
        over[over] = f.occ[i[over], k[over]]
        gap = f.low[i[over], k[over]] - self.sgn * Q[over, 2] - rad[over]
        return over, gap

    def holds(self, P: np.ndarray) -> bool:
        """Whether tool points ``P`` (bearing on the blade, same frame as :meth:`clearance`)
        hold it: one well inside the outline, else points on both sides of the midline and
        none at the tip."""
        f, Q = self.f, (P - self.centre) @ self.frame
        i = np.clip(np.floor((Q[:, 0] - f.u0) / CELL).astype(int), 0, f.nu - 1)
        k = np.clip(np.floor((Q[:, 1] - f.v0) / CELL).astype(int), 0, f.nv - 1)
        if f.inner[i, k].any():
            return True
        v = Q[:, 1] - f.mid[i]
        return bool(not (f.occ[i, k] & f.tip_zone(i, k)).any() and (v > 0).any()
                    and (v < 0).any())
