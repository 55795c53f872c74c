"""The quasi-static solve: tool and leaves as pushers, Gauss-Seidel to a fixed point.

See the package docstring for the model; this is where the side memory, the bounds, slips,
breaks and contact events live.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sim.mechanics.body import LeafBody, tool_samples, wrap
from sim.mechanics.types import MechanicsEvent, MechanicsParams, MechanicsState
from sim.plants.model import Component, Plant

_EPS = 1e-9
_INF = math.inf


@dataclass
class _ToolHit:
    """The tool's bounds on one leaf this step, and what is needed to report the contact."""

    lower: float
    upper: float
    i_lo: int
    i_up: int
    dth: np.ndarray  # tool points' angle above the rest blade, rad
    s: np.ndarray
    r: np.ndarray
    cell: np.ndarray

    def binding(self, d: float) -> int:
        """The tool point that sets the deflection ``d``."""
        return self.i_lo if abs(d - self.lower) <= abs(d - self.upper) else self.i_up


def _assign_sides(sides, new, dth_prev, gap):
    """Give newly near pusher points the side they came from (+1 above, -1 below)."""
    sg = np.sign(dth_prev[new])
    sg = np.where(sg == 0, np.sign(gap[new]), sg)
    sides[new] = np.where(sg == 0, -1, sg)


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
        self._X_prev: np.ndarray | None = None
        self._prev_cache: dict[tuple[int, int], np.ndarray] = {}
        self._events: list[MechanicsEvent] = []

    # -- queries ---------------------------------------------------------------------------
    def deflection(self, leaf_id: int) -> float:
        return float(self._d[self._index[leaf_id]])

    def is_broken(self, leaf_id: int) -> bool:
        return bool(self._broken[self._index[leaf_id]])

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
        X = self._tool @ T[:3, :3].T + T[:3, 3]
        Xp = X if self._X_prev is None else self._X_prev
        d0, prm, ev = self._d.copy(), self.params, []
        self._prev_cache = {}  # leaf pushers' angles at the start of the step
        hits = self._tool_pass(X, Xp, d0, T[:3, 3] + T[:3, :3] @ self._tool_c)
        for _ in range(3):  # a slip lets the leaf spring back in the same step
            d, bind = self._solve(d0, hits)
            slipped = False
            for k in [k for k in hits if bind[k] and abs(d[k]) > prm.hold_angle]:
                h, lf = hits[k], self._leaves[k]
                i = h.binding(d[k])
                reason = "edge" if lf.at_edge(h.s[i], h.r[i], h.cell[i]) else ""
                if not reason and self._ring[i]:
                    n = lf.rotation(d[k]) @ lf.normal[h.cell[i]]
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
            gap = sides * h.r * wrap(h.dth - d[k]) - self._rad
            contact[k] = bind[k] or bool(np.any((sides != 0) & (gap <= prm.contact_tol)))
            if bind[k] and not self._broken[k]:
                i = h.binding(d[k])
                f = lf.truth.stiffness * abs(d[k]) / max(float(h.r[i]), 1e-3)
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
            s, r, th = lf.cyl(X)
            foot, thb, cell = lf.lookup(s, r)
            dth = wrap(th - thb)
            rel = wrap(dth - d0[k])
            gap = r * rel
            m = foot & (sides == 0)
            if m.any():
                sp, rp, thp = lf.cyl(Xp)
                dthp = wrap(thp - lf.lookup(sp, rp)[1] - d0[k])
                crossed = (np.sign(dthp) != np.sign(rel)) & (np.abs(dthp) < np.pi / 2) \
                    & (np.abs(rel) < np.pi / 2)
                _assign_sides(sides, m & ((np.abs(gap) < rad + prm.near_margin) | crossed),
                              dthp, gap)
            sides[(sides != 0) & (~foot | (sides * gap > rad + prm.release_margin))] = 0
            if not sides.any():
                continue
            off = np.arcsin(np.clip(rad / np.maximum(r, 1e-9), 0, 1))
            lo = np.where(sides < 0, dth + off, -_INF)
            up = np.where(sides > 0, dth - off, _INF)
            i_lo, i_up = int(np.argmax(lo)), int(np.argmin(up))
            hits[k] = _ToolHit(float(lo[i_lo]), float(up[i_up]), i_lo, i_up, dth, s, r, cell)
        return hits

    def _rearm(self, X, d) -> None:
        """A leaf that slipped feels the tool again once the tool is clear of it."""
        prm = self.params
        for k in np.nonzero(self._released)[0]:
            lf = self._leaves[k]
            s, r, th = lf.cyl(X)
            foot, thb, _ = lf.lookup(s, r)
            gap = r * wrap(th - thb - d[k])
            if not np.any(foot & (np.abs(gap) < self._rad + prm.near_margin)):
                self._released[k] = False

    def _pair(self, k: int, j: int, d, d0, Y) -> tuple[float, float]:
        """Bounds on leaf ``k`` from the blade points ``Y`` of deflected leaf ``j``."""
        prm, lf, c = self.params, self._leaves[k], self.params.leaf_clearance
        s, r, th = lf.cyl(Y)
        foot, thb, _ = lf.lookup(s, r)
        sides = self._leaf_sides.get((k, j))
        if sides is None and not foot.any():
            return -_INF, _INF
        dth = wrap(th - thb)
        rel = wrap(dth - d[k])
        gap = r * rel
        if sides is None:
            sides = np.zeros(len(Y), np.int8)
        m = foot & (sides == 0)
        if m.any():
            dthp = self._prev_cache.get((k, j))
            if dthp is None:
                sp, rp, thp = lf.cyl(self._leaves[j].points(d0[j]))
                dthp = self._prev_cache[(k, j)] = wrap(thp - lf.lookup(sp, rp)[1] - d0[k])
            crossed = (np.sign(dthp) != np.sign(rel)) & (np.abs(dthp) < np.pi / 2) \
                & (np.abs(rel) < np.pi / 2)
            _assign_sides(sides, m & ((np.abs(gap) < c + prm.near_margin) | crossed), dthp, gap)
        sides[(sides != 0) & (~foot | (sides * gap > c + prm.release_margin))] = 0
        if not sides.any():
            self._leaf_sides.pop((k, j), None)
            return -_INF, _INF
        self._leaf_sides[(k, j)] = sides
        off = np.arcsin(np.clip(c / np.maximum(r, 1e-9), 0, 1))
        lo = np.where(sides < 0, dth + off, -_INF).max()
        up = np.where(sides > 0, dth - off, _INF).min()
        return float(lo), float(up)

    def _solve(self, d0: np.ndarray, hits: dict[int, _ToolHit]):
        """Gauss-Seidel over the leaves: each takes the δ closest to rest within its bounds."""
        prm, n = self.params, len(self._leaves)
        d, prio, bind = d0.copy(), self._prio.copy(), np.zeros(n, bool)
        target = np.where(self._broken, d0, 0.0)  # a broken leaf has no restoring torque
        margin = prm.release_margin + prm.leaf_clearance
        reach = (self._rho + margin)[:, None]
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
                x, src, tb = target[k], -1, False
                if lo <= up:
                    x = min(max(x, lo), up)
                    src = s_lo if x == lo else (s_up if x == up else -1)
                elif prio[s_lo] != prio[s_up]:  # pinched between leaves: the stronger push wins
                    x, src = (lo, s_lo) if prio[s_lo] < prio[s_up] else (up, s_up)
                else:
                    x, src = min(max(d0[k], up), lo), s_lo
                h = hits.get(k)
                if h is not None:
                    if h.lower > h.upper:  # caught between tool points: split the difference
                        x, tb = 0.5 * (h.lower + h.upper), True
                    elif x < h.lower or (x == h.lower and x > target[k]):
                        x, tb = h.lower, True
                    elif x > h.upper or (x == h.upper and x < target[k]):
                        x, tb = h.upper, True
                prio[k] = 0 if tb else (prio[src] + 1 if src >= 0 else _INF)
                change = max(change, abs(x - d[k]))
                if x != d[k]:
                    d[k] = x
                    pts.pop(k, None)
                bind[k] = tb
            if change < prm.tol:
                break
        self._prio = prio
        return d, bind

