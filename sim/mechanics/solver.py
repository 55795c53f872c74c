"""The quasi-static solve: tool and leaves as pushers, Gauss-Seidel to a fixed point.

See the package docstring for the model; this is where the side memory, the bounds, slips,
breaks and contact events live.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sim.mechanics.body import LeafBody, tool_samples
from sim.mechanics.types import MechanicsEvent, MechanicsParams, MechanicsState
from sim.plants.model import Component, Plant

_EPS = 1e-9
_INF = math.inf
_REPROBE = math.radians(1.0)  # re-probe the tool when a leaf turns further than this


@dataclass
class _ToolHit:
    """The tool's bounds on one leaf, probed at the deflection ``ref``."""

    ref: float
    lower: float
    upper: float
    i_lo: int
    i_up: int
    cell: np.ndarray
    g: np.ndarray  # distance of each tool point above the blade at ``ref``
    gd: np.ndarray  # its rate with δ
    lever: np.ndarray

    def binding(self, d: float) -> int:
        """The tool point that sets the deflection ``d``."""
        return self.i_lo if abs(d - self.lower) <= abs(d - self.upper) else self.i_up


def _bounds(sides, g, lever, P, Q, rad, ref, min_cos):
    """δ bounds keeping every sided point ``rad`` clear on its side of its blade cell's plane.

    Exact for a plane: the point circles the hinge relative to the blade, so the bound is where
    ``g - P + P cos Δ + Q sin Δ`` reaches ±rad.  A point moving nearly tangentially to the blade
    (|Q| < min_cos·lever), or whose circle never reaches the offset plane, sets no bound: turning
    the leaf cannot push it away, it slides along.
    """
    T = np.where(sides < 0, -rad, rad)
    R = np.hypot(P, Q)
    c = (T - g + P) / np.maximum(R, 1e-12)
    push = (sides != 0) & (np.abs(Q) > min_cos * lever) & (np.abs(c) <= 1)
    phi, al = np.arctan2(Q, P), np.arccos(np.clip(c, -1, 1))
    lower = sides * Q > 0  # turning the leaf up (+δ) moves it away from this point
    # the crossing where g falls through T (φ + α) or rises through it (φ - α)
    falls = lower == (sides < 0)
    step = (np.where(falls, phi + al, phi - al) + np.pi) % (2 * np.pi) - np.pi
    lo = np.where(push & lower, ref + step, -_INF)
    up = np.where(push & ~lower, ref + step, _INF)
    return lo, up


def _update_sides(sides, foot, g, foot_p, g_p, rad, prm: MechanicsParams) -> None:
    """Side memory of pusher points on one blade, updated in place (+1 above, -1 below).

    A point coming near the blade takes the side it came from: where it was at the previous
    step, if it was beside the blade then, else where it is (a jump, or an entry over the edge).
    One that went through the blade within the step counts too.  Points that leave the
    footprint or get ``release_margin`` clear are forgotten.
    """
    m = foot & (sides == 0)
    if m.any():
        came = foot_p & (np.abs(g_p) < rad + prm.release_margin)
        sg = np.where(came & (g_p != 0), np.sign(g_p), np.sign(g))
        new = m & ((np.abs(g) < rad + prm.near_margin) | (came & (sg != np.sign(g))))
        sides[new] = np.where(sg[new] == 0, -1, sg[new])
    sides[(sides != 0) & (~foot | (sides * g > rad + prm.release_margin))] = 0


class LeafMechanics:
    """The leaves of one plant under the ring tool; call :meth:`step` once per arm tick."""

    def __init__(self, plant: Plant, params: MechanicsParams | None = None):
        self.plant = plant
        self.params = prm = params or MechanicsParams()
        self._leaves = [LeafBody(lf, plant.component(lf.leaf_id).mesh, prm) for lf in plant.leaves]
        self._index = {lf.leaf_id: k for k, lf in enumerate(plant.leaves)}
        self._tool, self._rad, self._ring = tool_samples(prm)
        self._tool_c = self._tool.mean(0)
        self._tool_R = float(np.linalg.norm(self._tool - self._tool_c, axis=1).max()
                             + self._rad.max())
        L = self._leaves
        self._P = np.array([lf.p for lf in L]).reshape(-1, 3)
        self._A = np.array([lf.a for lf in L]).reshape(-1, 3)
        self._C0 = np.array([lf.c0 for lf in L]).reshape(-1, 3)
        self._rho = np.array([lf.rho for lf in L])
        self._break = np.array([lf.truth.break_angle for lf in L])
        self.reset()

    def reset(self) -> None:
        """Back to rest: every leaf unbroken and undeflected, no history."""
        n = len(self._leaves)
        self._d = np.zeros(n)
        self._prio = np.full(n, _INF)
        self._broken = np.zeros(n, bool)
        self._released = np.zeros(n, bool)
        self._contact = np.zeros(n, bool)
        self._tool_sides = np.zeros((n, len(self._tool)), np.int8)
        self._leaf_sides: dict[tuple[int, int], np.ndarray] = {}
        self._pair_cache: dict[tuple[int, int], tuple] = {}  # (δ_j, δ_k, lower, upper)
        self._X = self._X_prev = None
        self._prev_cache: dict[tuple[int, int], tuple] = {}
        self._events: list[MechanicsEvent] = []

    # -- queries ---------------------------------------------------------------------------
    def deflection(self, leaf_id: int) -> float:
        return float(self._d[self._index[leaf_id]])

    def is_broken(self, leaf_id: int) -> bool:
        return bool(self._broken[self._index[leaf_id]])

    def bend(self, leaf_id: int, angle: float) -> None:
        """Put one leaf at ``angle`` rad about its hinge directly, no tool (evaluation only:
        what a tool that hid nothing and held perfectly would show)."""
        self._d[self._index[leaf_id]] = float(angle)

    @property
    def events(self) -> list[MechanicsEvent]:
        return list(self._events)

    def leaf_transform(self, leaf_id: int) -> np.ndarray:
        """4×4 rotation about the hinge to apply to the leaf's blade and petiole meshes."""
        k = self._index[leaf_id]
        return self._leaves[k].transform(float(self._d[k]))

    def deformed_components(self) -> list[Component]:
        """The plant's components with deflected leaves moved (others are the same objects)."""
        out = []
        for c in self.plant.components:
            k = self._index.get(c.leaf_id) if c.leaf_id is not None else None
            if k is None or abs(self._d[k]) <= _EPS:
                out.append(c)
            else:
                T = self._leaves[k].transform(float(self._d[k]))
                out.append(dataclasses.replace(c, mesh=c.mesh.transformed(T)))
        return out

    # -- stepping --------------------------------------------------------------------------
    def step(self, T_plant_tcp: np.ndarray, t: float) -> MechanicsState:
        """Move the tool to ``T_plant_tcp`` (plant frame, TCP at the ring centre) at time ``t``.

        Steps must stay under ``near_margin`` (≤ 2 mm is safe): a pusher's side is read from
        where it was at the previous step.
        """
        T = np.asarray(T_plant_tcp, float)
        X = self._X = self._tool @ T[:3, :3].T + T[:3, 3]
        Xp = X if self._X_prev is None else self._X_prev
        d0, prm, ev = self._d.copy(), self.params, []
        self._prev_cache = {}  # leaf pushers' distances at the start of the step
        hits = self._tool_pass(X, Xp, d0, T[:3, 3] + T[:3, :3] @ self._tool_c)
        for _ in range(3):  # a slip lets the leaf spring back in the same step
            d, bind = self._solve(d0, hits)
            slipped = False
            for k in [k for k in hits if bind[k] and abs(d[k]) > prm.hold_angle]:
                h, lf = hits[k], self._leaves[k]
                i = h.binding(d[k])
                reason = "edge" if self._off_edge(k, h, d[k]) else ""
                if not reason and self._ring[i]:
                    n = lf.normal_at(h.cell[i], d[k])
                    if math.acos(min(1.0, abs(float(n @ T[:3, 2])))) > prm.slip_angle:
                        reason = "angle"
                if reason:
                    ev.append(MechanicsEvent("slip", lf.truth.leaf_id, t, float(d[k]), reason))
                    self._released[k], slipped = True, True
                    self._tool_sides[k] = 0
                    del hits[k]
            if not slipped:
                break
        self._d, self._X_prev = d, X
        for k in np.nonzero(~self._broken & (np.abs(d) > self._break))[0]:
            self._broken[k] = True
            ev.append(MechanicsEvent("break", self._leaves[k].truth.leaf_id, t, float(d[k])))
        for key in [key for key in self._leaf_sides if abs(d[key[1]]) <= _EPS]:
            del self._leaf_sides[key]
        contact, forces, F = np.zeros(len(d), bool), {}, np.zeros(3)
        for k, h in hits.items():
            lf, sides = self._leaves[k], self._tool_sides[k]
            clear = sides * (h.g + h.gd * (d[k] - h.ref)) - self._rad
            contact[k] = bind[k] or bool(np.any((sides != 0) & (clear <= prm.contact_tol)))
            if bind[k] and not self._broken[k]:
                i = h.binding(d[k])
                f = lf.truth.stiffness * abs(d[k]) / max(float(h.lever[i]), 1e-3)
                tan = np.cross(lf.a, X[i] - lf.p)
                forces[lf.truth.leaf_id] = float(f)
                F -= np.sign(d[k]) * f * tan / max(np.linalg.norm(tan), 1e-12)
        self._rearm(X, d)
        for k in np.nonzero(contact != self._contact)[0]:
            kind = "contact_start" if contact[k] else "contact_end"
            ev.append(MechanicsEvent(kind, self._leaves[k].truth.leaf_id, t, float(d[k])))
        self._contact = contact
        self._events.extend(ev)
        ids = [lf.truth.leaf_id for lf in self._leaves]
        return MechanicsState(
            t=t, deflections={i: float(x) for i, x in zip(ids, d, strict=True)},
            contacts=[ids[k] for k in np.nonzero(contact)[0]], forces=forces, tool_force=F,
            events=ev, broken=[ids[k] for k in np.nonzero(self._broken)[0]])

    def _off_edge(self, k: int, h: _ToolHit, d: float) -> bool:
        """Whether the tool holds leaf ``k`` only by its edge: at the tip or at one side.

        The support is every tool point within ``support_tol`` of touching; a leaf resting on
        the ring by both side edges (a ring wider than a leaf with curled-down margins) is held.
        """
        sides = self._tool_sides[k]
        clear = sides * (h.g + h.gd * (d - h.ref)) - self._rad
        sup = (sides != 0) & (clear <= self.params.support_tol)
        sup[h.binding(d)] = True
        return self._edge_only(k, self._X[sup], d)

    def _edge_only(self, k: int, X: np.ndarray, d: float) -> bool:
        """The slip rule's test: support points ``X`` all at the tip or one side edge."""
        tip, side, v = self._leaves[k].at_edge(X, d)
        if not (tip | side).all():
            return False
        return bool(tip.any() or not ((v > 0).any() and (v < 0).any()))

    def held_by_edge_only(self, leaf_id: int, X) -> bool:
        """Whether a tool resting on leaf ``leaf_id`` (as it is turned now) at the points ``X``
        (plant frame) would bear it only by its tip or one side edge — where it slips off
        (evaluation: a tool pose placed by hand, not stepped)."""
        k = self._index[leaf_id]
        return self._edge_only(k, np.asarray(X, float).reshape(-1, 3), float(self._d[k]))

    def _centres(self, d: np.ndarray) -> np.ndarray:
        """Blade bounding-sphere centres with the leaves deflected by ``d`` (Rodrigues)."""
        v, a = self._C0 - self._P, self._A
        c, s = np.cos(d)[:, None], np.sin(d)[:, None]
        return self._P + v * c + np.cross(a, v) * s + a * (a * v).sum(1, keepdims=True) * (1 - c)

    def _tool_pass(self, X, Xp, d0, centre) -> dict[int, _ToolHit]:
        """Sides and bounds of the tool's points on every leaf it is near (sphere early-out)."""
        prm, rad = self.params, self._rad
        cen = self._centres(d0)
        reach = self._rho + self._tool_R + prm.release_margin
        near_leaf = np.linalg.norm(cen - centre, axis=1) <= reach
        idx = np.nonzero(near_leaf)[0]  # then point by point against those blades' spheres
        reach = (self._rho[idx] + prm.release_margin)[:, None] + rad
        near_leaf[idx] = (np.linalg.norm(X[None] - cen[idx][:, None], axis=2) <= reach).any(1)
        self._tool_sides[~near_leaf] = 0
        hits = {}
        for k in np.nonzero(near_leaf & ~self._released)[0]:
            lf, sides = self._leaves[k], self._tool_sides[k]
            foot, cell, g, lever, P, Q = lf.probe(X, d0[k])
            if (foot & (sides == 0)).any():
                foot_p, _, g_p = lf.probe(Xp, d0[k])[:3]
                _update_sides(sides, foot, g, foot_p, g_p, rad, prm)
            else:
                _update_sides(sides, foot, g, foot, g, rad, prm)
            if sides.any():
                hits[k] = self._hit(sides, d0[k], cell, g, lever, P, Q)
        return hits

    def _hit(self, sides, ref, cell, g, lever, P, Q) -> _ToolHit:
        lo, up = _bounds(sides, g, lever, P, Q, self._rad, ref, self.params.min_push_cos)
        i_lo, i_up = int(np.argmax(lo)), int(np.argmin(up))
        return _ToolHit(ref, float(lo[i_lo]), float(up[i_up]), i_lo, i_up, cell, g, Q, lever)

    def _reprobe(self, k: int, d: float) -> _ToolHit:
        """The tool's bounds on leaf ``k`` probed again about ``d`` (sides kept)."""
        _, cell, g, lever, P, Q = self._leaves[k].probe(self._X, d)
        return self._hit(self._tool_sides[k], d, cell, g, lever, P, Q)

    def _rearm(self, X, d) -> None:
        """A leaf that slipped feels the tool again once the tool is clear of it."""
        for k in np.nonzero(self._released)[0]:
            foot, _, g, _, _, _ = self._leaves[k].probe(X, d[k])
            if not np.any(foot & (np.abs(g) < self._rad + self.params.near_margin)):
                self._released[k] = False

    def _pair(self, k: int, j: int, d, d0, Y) -> tuple[float, float]:
        """Bounds on leaf ``k`` from the blade points ``Y`` of deflected leaf ``j``."""
        hit = self._pair_cache.get((k, j))
        if hit is not None and hit[0] == d[j] and hit[1] == d[k]:  # neither moved: same answer
            return hit[2], hit[3]
        lo, up = self._pair_bounds(k, j, d, d0, Y)
        self._pair_cache[(k, j)] = (d[j], d[k], lo, up)
        return lo, up

    def _pair_bounds(self, k: int, j: int, d, d0, Y) -> tuple[float, float]:
        prm, lf, c = self.params, self._leaves[k], self.params.leaf_clearance
        foot, _, g, lever, P, Q = lf.probe(Y, d[k])
        sides = self._leaf_sides.get((k, j))
        if sides is None:
            if not foot.any():
                return -_INF, _INF
            sides = np.zeros(len(Y), np.int8)
        if (foot & (sides == 0)).any():
            prev = self._prev_cache.get((k, j))
            if prev is None:
                prev = self._prev_cache[(k, j)] = \
                    lf.probe(self._leaves[j].points(d0[j]), d0[k])[:3]
            _update_sides(sides, foot, g, prev[0], prev[2], c, prm)
        else:
            _update_sides(sides, foot, g, foot, g, c, prm)
        if not sides.any():
            self._leaf_sides.pop((k, j), None)
            return -_INF, _INF
        self._leaf_sides[(k, j)] = sides
        lo, up = _bounds(sides, g, lever, P, Q, c, d[k], prm.min_push_cos)
        return float(lo.max()), float(up.min())

    def _solve(self, d0: np.ndarray, hits: dict[int, _ToolHit]):
        """Gauss-Seidel over the leaves: each takes the δ closest to rest within its bounds.

        Pushes run down the chain from the tool: a leaf feels only leaves nearer the tool than
        itself (``prio``: 0 held by the tool, 1 pushed by such a leaf, ...), so two leaves can
        never hold each other up.
        """
        prm, n = self.params, len(self._leaves)
        d, prio, bind = d0.copy(), self._prio.copy(), np.zeros(n, bool)
        target = np.where(self._broken, d0, 0.0)  # a broken leaf has no restoring torque
        margin = prm.release_margin + prm.leaf_clearance
        reach = (self._rho + margin)[:, None]
        last = _INF
        for _ in range(prm.max_iterations):
            movers = np.nonzero(np.abs(d) > _EPS)[0]
            active = set(hits) | set(np.nonzero(d0 != 0)[0]) | set(movers)
            overlap = np.zeros((n, n), bool)
            pts = {}
            if movers.size:
                cen = self._centres(d)
                dist = np.linalg.norm(cen[movers][:, None] - cen[None], axis=2)
                overlap[movers] = dist <= self._rho[movers][:, None] + self._rho[None] + margin
                overlap[movers, movers] = False
                active |= set(np.nonzero(overlap.any(0))[0])
            change = 0.0
            for k in sorted(active, key=lambda k: (prio[k], k)):
                lo, up, s_lo, s_up = -_INF, _INF, -1, -1
                for j in np.nonzero(overlap[:, k])[0]:
                    if prio[j] >= prio[k]:  # k pushes j, or neither reaches back to the tool
                        self._leaf_sides.pop((k, j), None)
                        self._pair_cache.pop((k, j), None)
                        continue
                    if j not in pts:  # j's points, and which blade spheres they reach
                        Y = self._leaves[j].points(d[j])
                        near = np.linalg.norm(Y[None] - cen[:, None], axis=2) <= reach
                        pts[j] = Y, near.any(1)
                    if not pts[j][1][k] and (k, j) not in self._leaf_sides:
                        continue
                    a, b = self._pair(k, j, d, d0, pts[j][0])
                    if a > lo:
                        lo, s_lo = a, j
                    if b < up:
                        up, s_up = b, j
                x, src = target[k], -1
                if lo <= up:
                    x = min(max(x, lo), up)
                    src = s_lo if x == lo else (s_up if x == up else -1)
                elif prio[s_lo] != prio[s_up]:  # pinched between leaves: the stronger push wins
                    x, src = (lo, s_lo) if prio[s_lo] < prio[s_up] else (up, s_up)
                else:  # straddled by one leaf (or equals): keep to the nearer bound
                    x, src = (lo, s_lo) if abs(lo - d[k]) <= abs(up - d[k]) else (up, s_up)
                x, tb = self._apply_tool(k, x, target[k], hits)
                # a broken leaf left alone is a fixed support, like the tool's end of a chain
                prio[k] = 0 if tb else (prio[src] + 1 if src >= 0 else
                                        (0.5 if self._broken[k] else _INF))
                change = max(change, abs(x - d[k]))
                if x != d[k]:
                    d[k] = x
                    pts.pop(k, None)
                bind[k] = tb
            # done, or creeping (tangled leaves): let the next steps carry on from here
            if change < prm.tol or (change < 100 * prm.tol and change > 0.7 * last):
                break
            last = change
        self._prio = prio
        return d, bind

    def _apply_tool(self, k: int, x: float, target: float, hits) -> tuple[float, bool]:
        """Clip ``x`` into the tool's bounds on leaf ``k`` (the tool wins over leaves)."""
        h, x_leaf = hits.get(k), x
        for _ in range(4):  # probe again while the answer moves far (other blade cells)
            if h is None:
                return x, False
            if h.lower > h.upper:  # caught between tool points: split the difference
                x, tb = 0.5 * (h.lower + h.upper), True
            elif x_leaf < h.lower or (x_leaf == h.lower and x_leaf > target):
                x, tb = h.lower, True
            elif x_leaf > h.upper or (x_leaf == h.upper and x_leaf < target):
                x, tb = h.upper, True
            else:
                x, tb = x_leaf, False
            if abs(x - h.ref) <= _REPROBE:
                break
            h = hits[k] = self._reprobe(k, x)
        return x, tb
