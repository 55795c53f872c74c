"""One leaf as a hinged rigid body, and the ring tool as contact points.

Why a height field: a blade is nearly single-valued in its hinge-centred cylindrical coordinates,
so "which side of the blade is this point on" is one grid lookup, cheap enough for 250 Hz.
"""

from __future__ import annotations

import math

import numpy as np

from sim.mechanics.types import MechanicsParams
from sim.plants.model import LeafTruth, Mesh

INF = math.inf


def wrap(x):
    """Angles to [-π, π)."""
    return (x + np.pi) % (2 * np.pi) - np.pi


def _shift(a: np.ndarray, di: int, dj: int) -> np.ndarray:
    """``a[i + di, j + dj]`` on the first two axes, zero outside."""
    out = np.zeros_like(a)
    n, m = a.shape[:2]
    out[max(-di, 0):n + min(-di, 0), max(-dj, 0):m + min(-dj, 0)] = \
        a[max(di, 0):n + min(di, 0), max(dj, 0):m + min(dj, 0)]
    return out


_NBRS = ((1, 0), (-1, 0), (0, 1), (0, -1))


class LeafBody:
    """One leaf's rigid body: hinge frame, blade height field θ_b(s, r), pusher samples."""

    def __init__(self, truth: LeafTruth, blade: Mesh, prm: MechanicsParams):
        self.truth = truth
        self.p = np.asarray(truth.attachment, float)
        a = np.asarray(truth.hinge_axis, float)
        a = a / np.linalg.norm(a)
        w = blade.area_weighted_centroid() - self.p
        er = w - a * (w @ a)
        if np.linalg.norm(er) < 1e-9:
            er = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        er = er / np.linalg.norm(er)
        self.a, self.er, self.eu = a, er, np.cross(a, er)
        self.B = np.stack([a, er, self.eu], axis=1)
        V = blade.vertices
        lo, hi = V.min(0), V.max(0)
        self.c0 = 0.5 * (lo + hi)
        self.rho = float(np.linalg.norm(V - self.c0, axis=1).max())
        self._grid(blade, prm)
        idx = [int(np.argmax(np.linalg.norm(V - self.p, axis=1)))]  # farthest-point sampling
        dist = np.linalg.norm(V - V[idx[0]], axis=1)
        for _ in range(min(len(V), prm.leaf_samples) - 1):
            idx.append(int(np.argmax(dist)))
            dist = np.minimum(dist, np.linalg.norm(V - V[idx[-1]], axis=1))
        self.ps, self.pr, self.pth = self.cyl(V[idx])

    def cyl(self, X):
        q = (X - self.p) @ self.B
        return q[:, 0], np.hypot(q[:, 1], q[:, 2]), np.arctan2(q[:, 2], q[:, 1])

    def _grid(self, mesh: Mesh, prm: MechanicsParams):
        s, r, th = self.cyl(mesh.vertices)
        h = max(max(np.ptp(s), np.ptp(r)) / prm.grid_cells, 5e-4)
        self.h, self.s0, self.r0 = h, s.min() - h, r.min() - h
        self.ns = int(np.ceil((s.max() - self.s0) / h)) + 2
        self.nr = int(np.ceil((r.max() - self.r0) / h)) + 2
        tri = np.stack([s, r, th], 1)[mesh.faces]
        e = np.linalg.norm(tri[:, [1, 2, 0], :2] - tri[:, :, :2], axis=2).max(1)
        n = int(np.clip(np.ceil(np.percentile(e, 95) / (0.5 * h)), 1, 10)) if len(e) else 1
        W = np.array([(i, j, n - i - j) for i in range(n + 1) for j in range(n + 1 - i)]) / n
        smp = np.einsum("kv,fvc->fkc", W, tri).reshape(-1, 3)
        t3 = mesh.triangles()
        fn = np.cross(t3[:, 1] - t3[:, 0], t3[:, 2] - t3[:, 0])
        fn = np.repeat(fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-18),
                       len(W), axis=0)
        ii = np.clip(((smp[:, 0] - self.s0) / h).astype(int), 0, self.ns - 1)
        jj = np.clip(((smp[:, 1] - self.r0) / h).astype(int), 0, self.nr - 1)
        cell, m = ii * self.nr + jj, self.ns * self.nr
        cnt = np.bincount(cell, minlength=m)
        acc = np.stack([np.bincount(cell, smp[:, 2], m)] +
                       [np.bincount(cell, fn[:, c], m) for c in range(3)], 1)
        shape = (self.ns, self.nr)
        filled = (cnt > 0).reshape(shape)
        val = (acc / np.maximum(cnt, 1)[:, None]).reshape(shape + (4,))
        valid = filled | (sum(_shift(filled, *d) for d in _NBRS) >= 3)  # close pin holes
        while not filled.all():  # extend by the nearest values, for points outside the blade
            num = sum(_shift(filled, *d).astype(int) for d in _NBRS)
            new = ~filled & (num > 0)
            if not new.any():
                break
            tot = sum(_shift(val * filled[..., None], *d) for d in _NBRS)
            val[new] = tot[new] / num[new][:, None]
            filled |= new
        # the blade's outline: its tip (largest r) per s column and its sides (s) per r row
        self.r_tip = np.full(self.ns, -INF)
        np.maximum.at(self.r_tip, ii, smp[:, 1])
        self.s_lo, self.s_hi = np.full(self.nr, INF), np.full(self.nr, -INF)
        np.minimum.at(self.s_lo, jj, smp[:, 0])
        np.maximum.at(self.s_hi, jj, smp[:, 0])
        self.margin = prm.edge_margin
        nrm = val[..., 1:].reshape(-1, 3)
        self.valid = valid.ravel()
        self.theta = val[..., 0].ravel()
        self.normal = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-18)

    def lookup(self, s, r):
        """Footprint flag, rest blade angle θ_b and cell index at hinge coordinates (s, r)."""
        i = np.floor((s - self.s0) / self.h).astype(int)
        j = np.floor((r - self.r0) / self.h).astype(int)
        inside = (i >= 0) & (i < self.ns) & (j >= 0) & (j < self.nr)
        # off the grid: the nearest border cell, so the height field extends beyond the blade
        cell = np.minimum(np.maximum(i, 0), self.ns - 1) * self.nr \
            + np.minimum(np.maximum(j, 0), self.nr - 1)
        return inside & self.valid[cell], self.theta[cell], cell

    def at_edge(self, s: float, r: float, cell: int) -> bool:
        """Whether (s, r) is within the edge margin of the tip or a side (not of the base)."""
        i, j, m = cell // self.nr, cell % self.nr, self.margin
        return bool(r > self.r_tip[i] - m or s < self.s_lo[j] + m or s > self.s_hi[j] - m)

    def points(self, d: float) -> np.ndarray:
        """The pusher samples with the leaf deflected by ``d``."""
        ang = self.pth + d
        q = np.stack([self.ps, self.pr * np.cos(ang), self.pr * np.sin(ang)], 1)
        return q @ self.B.T + self.p

    def rotation(self, d: float) -> np.ndarray:
        a = self.a
        K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        return np.eye(3) + math.sin(d) * K + (1 - math.cos(d)) * (K @ K)

    def transform(self, d: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = R = self.rotation(d)
        T[:3, 3] = self.p - R @ self.p
        return T


def tool_samples(prm: MechanicsParams):
    """Ring centre line and handle axis in the TCP frame: points, contact radii, ring flags."""
    rc = prm.ring_radius + prm.tube_radius
    phi = 2 * np.pi * np.arange(prm.ring_samples) / prm.ring_samples
    ring = np.stack([rc * np.cos(phi), rc * np.sin(phi), 0 * phi], 1)
    m = max(2, math.ceil(prm.handle_length / prm.handle_spacing) + 1)
    hx = np.linspace(rc + prm.tube_radius, rc + prm.tube_radius + prm.handle_length, m)
    handle = np.stack([hx, 0 * hx, 0 * hx], 1)
    rad = np.r_[np.full(len(ring), prm.tube_radius), np.full(m, prm.handle_radius)]
    return np.vstack([ring, handle]), rad, np.r_[np.ones(len(ring), bool), np.zeros(m, bool)]
