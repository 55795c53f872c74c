"""One leaf as a hinged rigid body, and the ring tool as contact points.

Why a height field along the blade's own normal: blades are close to single-valued seen along
their mean normal (the generated presets are to well under a millimetre), while in the hinge's
cylindrical coordinates a blade that hangs from a long petiole folds over itself by centimetres.
Piecewise tangent planes per grid cell make "how far is this point above the blade, and how fast
does that change as the leaf turns" one lookup, cheap enough for 250 Hz.
"""

from __future__ import annotations

import math

import numpy as np

from sim.mechanics.types import MechanicsParams
from sim.plants.model import LeafTruth, Mesh

INF = math.inf
_EYE = np.eye(3)


def _shift(a: np.ndarray, di: int, dj: int) -> np.ndarray:
    """``a[i + di, j + dj]`` on the first two axes, zero outside."""
    out = np.zeros_like(a)
    n, m = a.shape[:2]
    out[max(-di, 0):n + min(-di, 0), max(-dj, 0):m + min(-dj, 0)] = \
        a[max(di, 0):n + min(di, 0), max(dj, 0):m + min(dj, 0)]
    return out


_NBRS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def _unit(v, fallback):
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else np.asarray(fallback, float)


class LeafBody:
    """One leaf's rigid body: hinge, blade frame (u base→tip, v across, w top normal), grid."""

    def __init__(self, truth: LeafTruth, blade: Mesh, prm: MechanicsParams):
        self.truth = truth
        self.p = np.asarray(truth.attachment, float)
        self.a = a = _unit(np.asarray(truth.hinge_axis, float), [0, 0, 1.0])
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        self._K, self._K2 = K, K @ K
        V, t = blade.vertices, blade.triangles()
        fn = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        w = _unit(fn.sum(0), truth.normal)
        u = np.asarray(truth.principal_axis, float)
        u = _unit(u - w * (u @ w), np.cross(a, w))
        self.F = np.stack([u, np.cross(w, u), w], axis=1)  # blade frame axes, plant frame
        self._M, self._M_d = self.F, 0.0
        self.o = blade.area_weighted_centroid()
        self.qp, self.qa = (self.p - self.o) @ self.F, a @ self.F  # hinge in the blade frame
        lo, hi = V.min(0), V.max(0)
        self.c0 = 0.5 * (lo + hi)
        self.rho = float(np.linalg.norm(V - self.c0, axis=1).max())
        self._grid(blade, fn, prm)
        idx = [int(np.argmax(np.linalg.norm(V - self.p, axis=1)))]  # farthest-point sampling
        dist = np.linalg.norm(V - V[idx[0]], axis=1)
        for _ in range(min(len(V), prm.leaf_samples) - 1):
            idx.append(int(np.argmax(dist)))
            dist = np.minimum(dist, np.linalg.norm(V - V[idx[-1]], axis=1))
        self.samples = V[idx] - self.p

    def _grid(self, mesh: Mesh, fn: np.ndarray, prm: MechanicsParams):
        q = (mesh.vertices - self.o) @ self.F
        ext = np.ptp(q[:, :2], axis=0)
        h = max(float(ext.max()) / prm.grid_cells, 5e-4)
        self.h, self.u0, self.v0 = h, q[:, 0].min() - 2 * h, q[:, 1].min() - 2 * h  # 2-cell rim
        self.nu = int(np.ceil((q[:, 0].max() - self.u0) / h)) + 2
        self.nv = int(np.ceil((q[:, 1].max() - self.v0) / h)) + 2
        tri = q[mesh.faces]
        e = np.linalg.norm(tri[:, [1, 2, 0], :2] - tri[:, :, :2], axis=2).max(1)
        n = int(np.clip(np.ceil(np.percentile(e, 95) / (0.5 * h)), 1, 10)) if len(e) else 1
        W = np.array([(i, j, n - i - j) for i in range(n + 1) for j in range(n + 1 - i)]) / n
        smp = np.einsum("kv,fvc->fkc", W, tri).reshape(-1, 3)
        fq = fn @ self.F
        fq = np.repeat(fq / np.maximum(np.linalg.norm(fq, axis=1, keepdims=True), 1e-18),
                       len(W), axis=0)
        ii = np.clip(((smp[:, 0] - self.u0) / h).astype(int), 0, self.nu - 1)
        jj = np.clip(((smp[:, 1] - self.v0) / h).astype(int), 0, self.nv - 1)
        cell, m = ii * self.nv + jj, self.nu * self.nv
        cnt = np.bincount(cell, minlength=m)
        acc = np.stack([np.bincount(cell, c, m) for c in np.c_[smp, fq].T], 1)
        shape = (self.nu, self.nv)
        filled = (cnt > 0).reshape(shape)
        val = (acc / np.maximum(cnt, 1)[:, None]).reshape(shape + (6,))
        valid = filled | (sum(_shift(filled, *d) for d in _NBRS) >= 3)  # close pin holes
        while not filled.all():  # extend by the nearest planes, for points beside the blade
            num = sum(_shift(filled, *d).astype(int) for d in _NBRS)
            new = ~filled & (num > 0)
            if not new.any():
                break
            tot = sum(_shift(val * filled[..., None], *d) for d in _NBRS)
            val[new] = tot[new] / num[new][:, None]
            filled |= new
        # the outline: the tip (largest u) per v column and the sides (v) per u row
        self.u_tip = np.full(self.nv, -INF)
        np.maximum.at(self.u_tip, jj, smp[:, 0])
        self.v_lo, self.v_hi = np.full(self.nu, INF), np.full(self.nu, -INF)
        np.minimum.at(self.v_lo, ii, smp[:, 1])
        np.maximum.at(self.v_hi, ii, smp[:, 1])
        self.margin = prm.edge_margin
        val = val.reshape(-1, 6)
        self.valid, self.mean = valid.ravel(), val[:, :3]
        self.normal = n = val[:, 3:] / np.maximum(np.linalg.norm(val[:, 3:], axis=1,
                                                                 keepdims=True), 1e-18)
        self._tab = np.c_[n, np.cross(self.qa, n), ((self.mean - self.qp) * n).sum(1), n @ self.qa]
        self._ij0 = (self.qp[:2] - [self.u0, self.v0]) / h
        self._nij = np.array([self.nu, self.nv])

    def rotation(self, d: float) -> np.ndarray:
        return _EYE + math.sin(d) * self._K + (1 - math.cos(d)) * self._K2

    def _to_blade(self, d: float) -> np.ndarray:
        """Row-vector map from plant-frame offsets to the blade frame of the leaf turned back."""
        if d != self._M_d:
            self._M, self._M_d = self.rotation(d) @ self.F, d
        return self._M

    def transform(self, d: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = R = self.rotation(d)
        T[:3, 3] = self.p - R @ self.p
        return T

    def probe(self, X: np.ndarray, d: float):
        """Plant-frame points against the blade turned by ``d``.

        Returns the footprint flag, grid cell, signed distance ``g`` above the blade's local
        tangent plane (+ = top side), the point's distance from the hinge axis (its lever) and
        ``P``, ``Q``: turning the leaf a further Δ makes ``g(Δ) = g - P + P cos Δ + Q sin Δ``
        (the point circles the axis relative to the blade), so ``Q`` is dg/dδ.
        """
        v = (X - self.p) @ self._to_blade(d)  # from the hinge, in the blade frame
        ij = np.floor(v[:, :2] * (1 / self.h) + self._ij0).astype(int)
        inside = (ij >= 0).all(1) & (ij < self._nij).all(1)
        ij = np.minimum(np.maximum(ij, 0), self._nij - 1)
        cell = ij[:, 0] * self.nv + ij[:, 1]
        tab = self._tab[cell]  # n, axis × n, (mean - hinge)·n, axis·n
        vn = np.einsum("ij,ij->i", v, tab[:, :3])
        va = v @ self.qa
        lever = np.sqrt(np.maximum(np.einsum("ij,ij->i", v, v) - va * va, 0.0))
        Q = np.einsum("ij,ij->i", v, tab[:, 3:6])  # (v × axis)·n: motion across the blade
        return inside & self.valid[cell], cell, vn - tab[:, 6], lever, vn - va * tab[:, 7], Q

    def at_edge(self, X: np.ndarray, d: float):
        """Per point: within the edge margin of the tip, of a side (the base does not count),
        and the across-blade coordinate v (which side of the midline it is on)."""
        q = (X - self.p) @ self._to_blade(d) + self.qp
        i = np.clip(np.floor((q[:, 0] - self.u0) / self.h).astype(int), 0, self.nu - 1)
        j = np.clip(np.floor((q[:, 1] - self.v0) / self.h).astype(int), 0, self.nv - 1)
        m = self.margin
        side = (q[:, 1] < self.v_lo[i] + m) | (q[:, 1] > self.v_hi[i] - m)
        return q[:, 0] > self.u_tip[j] - m, side, q[:, 1]

    def normal_at(self, cell: int, d: float) -> np.ndarray:
        """The blade's top normal at ``cell``, plant frame, leaf turned by ``d``."""
        return self.rotation(d) @ (self.F @ self.normal[cell])

    def points(self, d: float) -> np.ndarray:
        """The pusher samples with the leaf turned by ``d``."""
        return self.samples @ self.rotation(d).T + self.p


def tool_samples(prm: MechanicsParams):
    """Ring centre line and handle axis in the TCP frame: points, contact radii, ring flags."""
    rc = prm.ring_radius + prm.tube_radius
    phi = 2 * np.pi * np.arange(prm.ring_samples) / prm.ring_samples
    ring = np.stack([rc * np.cos(phi), rc * np.sin(phi), 0 * phi], 1)
    m = max(2, math.ceil(prm.handle_length / prm.handle_spacing) + 1)
    # the handle runs from the ring back to the flange along TCP −x (config/robots/ring_tool.yaml)
    hx = -np.linspace(rc + prm.tube_radius, rc + prm.tube_radius + prm.handle_length, m)
    handle = np.stack([hx, 0 * hx, 0 * hx], 1)
    rad = np.r_[np.full(len(ring), prm.tube_radius), np.full(m, prm.handle_radius)]
    return np.vstack([ring, handle]), rad, np.r_[np.ones(len(ring), bool), np.zeros(m, bool)]
