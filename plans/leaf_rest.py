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
leaf's turn δ is the smallest in the pushed direction (0 first) at which every tool point over
the blade's outline is on the tool's side of it, clear by its radius.  The points then bearing
on the blade tell whether the tool holds it there (:class:`RestingContact`): the inspection
policy plans poses that hold it first — ring_support judges the ring at rest only, and a blade
that turns and slides along the ring can end up borne by its tip or one edge, where it slips.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CELL = 0.004  # m: the blade's height-field grid
STEP = np.radians(1.0)  # the turns tried, from rest outward
MAX_TURN = np.radians(90.0)
TOL = 0.0005  # m: a tool point this deep in the blade still counts as touching it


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
    T = np.asarray(T_tcp, float)
    P = np.vstack([ring, handle]) @ T[:3, :3].T + T[:3, 3]
    return P, np.r_[np.full(len(ring), rt), np.full(len(handle), rh)]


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


def resting_contact(leaf, T_tcp: np.ndarray, kind: str, *, T_start: np.ndarray | None = None,
                    tool_cfg: dict | None = None, max_turn: float = MAX_TURN,
                    tol: float | None = None) -> RestingContact:
    """The turn (rad, + lifts the tip toward the top normal) at which twin leaf ``leaf`` (a
    :class:`plans.primitives.LeafModel`, its hinge the hypothesis planned under) rests against
    the tool held at ``T_tcp`` (same frame), pushed by a ``kind`` "lift" (tool under the blade)
    or "push" (over it), and whether the tool holds it there (points within ``tol`` of the
    nearest bear on it; default the twin's height noise, plans.primitives.leaf_height_tol).
    ``T_start``: a tool pose on the way in (the stand-off), where every tool point over the
    blade is on the side it pushes from — a point then on the far side (the handle over a
    blade the ring lifts) never pushes it and is left out.  Turn 0.0, not held: the tool does
    not reach the blade; None: no turn up to ``max_turn`` clears the tool (it holds the blade
    through itself, or would turn it further than that)."""
    if kind not in ("lift", "push"):
        raise ValueError(f"kind must be 'lift' or 'push', got {kind!r}")
    from plans.primitives import twin_height_tol

    sgn = 1.0 if kind == "lift" else -1.0  # the tool is on the −normal side for a lift
    field = _BladeField(leaf, sgn)
    P, rad = tool_points(T_tcp, tool_cfg)
    if T_start is not None:
        over, gap = field.clearance(tool_points(T_start, tool_cfg)[0], rad)
        far_side = np.zeros(len(P), bool)
        far_side[over] = gap < -rad[over]
        P, rad = P[~far_side], rad[~far_side]
    axis, hinge = np.asarray(leaf.hinge_axis, float), np.asarray(leaf.hinge, float)
    for j in range(int(np.floor(max_turn / STEP)) + 1):
        d = sgn * j * STEP
        Q = _rotate(P, hinge, axis, -d)
        over, gap = field.clearance(Q, rad)
        if (gap >= -TOL).all():  # (none over the blade: it is free of the tool there)
            if not over.any():
                return RestingContact(float(d), False)
            if tol is None:  # the twin's height noise (primitives.leaf_height_tol), its grid
                f = field.f
                tol = twin_height_tol(f.iu * f.nv + f.jv, f.W)
            if gap.min() > tol:  # over the blade but off it: the leaf stays at rest
                return RestingContact(float(d), False)
            bear = np.nonzero(over)[0][gap <= gap.min() + tol]
            return RestingContact(float(d), field.holds(Q[bear]), len(bear))
    return RestingContact(None, False)


def resting_turn(leaf, T_tcp: np.ndarray, kind: str, **kw) -> float | None:
    """:func:`resting_contact`'s turn alone."""
    return resting_contact(leaf, T_tcp, kind, **kw).turn


class _BladeField:
    """The twin blade at rest as the tool meets it (plans.primitives.BladeHeightField ``f``,
    the grid ring_support judges a hold on), in the leaf's rest frame."""

    def __init__(self, leaf, sgn: float):
        from plans.primitives import BladeHeightField

        self.f = BladeHeightField(leaf, "below" if sgn > 0 else "above", CELL)
        self.sgn = sgn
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
