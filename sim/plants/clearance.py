"""Cheap clearance checks between a new leaf and what is already placed.

Blades are dense point clouds (vertices and face centres), kept in a uniform hash grid of
cells as large as the clearance, so a query looks at 27 cells per point; stems and petioles
are sparse centreline samples with radii, checked by brute force.
"""

from __future__ import annotations

import numpy as np

_OFFSETS = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
_K = np.int64(1 << 20)


def _keys(cells: np.ndarray) -> np.ndarray:
    c = cells.astype(np.int64) + (_K // 2)
    return (c[..., 0] * _K + c[..., 1]) * _K + c[..., 2]


class PointGrid:
    """Points in a hash grid; ``count_near`` counts query points within ``cell`` of any."""

    def __init__(self, cell: float):
        self.cell = float(cell)
        self.points = np.zeros((0, 3))
        self._keys = np.zeros(0, np.int64)
        self._order = np.zeros(0, np.int64)

    def add(self, pts: np.ndarray) -> None:
        self.points = np.concatenate([self.points, pts])
        keys = _keys(np.floor(self.points / self.cell))
        self._order = np.argsort(keys, kind="stable")
        self._keys = keys[self._order]

    def near(self, q: np.ndarray, dist: float | None = None) -> np.ndarray:
        """Boolean per query point: some stored point lies within ``dist`` (≤ cell)."""
        dist = self.cell if dist is None else min(dist, self.cell)
        out = np.zeros(len(q), bool)
        if not len(self.points) or not len(q):
            return out
        cells = np.floor(q / self.cell).astype(np.int64)
        keys = _keys(cells[:, None, :] + _OFFSETS[None]).ravel()
        lo = np.searchsorted(self._keys, keys, "left")
        hi = np.searchsorted(self._keys, keys, "right")
        cnt = hi - lo
        tot = int(cnt.sum())
        if tot == 0:
            return out
        qi = np.repeat(np.arange(len(keys)) // len(_OFFSETS), cnt)
        first = np.repeat(lo - (np.cumsum(cnt) - cnt), cnt) + np.arange(tot)
        pi = self._order[first]
        d2 = np.sum((q[qi] - self.points[pi]) ** 2, axis=1)
        np.logical_or.at(out, qi[d2 < dist * dist], True)
        return out


def near_tubes(q: np.ndarray, q_radius, centres: np.ndarray, radii: np.ndarray,
               gap: float) -> np.ndarray:
    """Boolean per query point: within ``q_radius + radius + gap`` of some tube sample."""
    if not len(centres) or not len(q):
        return np.zeros(len(q), bool)
    q_radius = np.broadcast_to(np.asarray(q_radius, dtype=np.float64), (len(q),))
    reach = q_radius.max() + radii.max() + gap
    box = np.all((centres > q.min(0) - reach) & (centres < q.max(0) + reach), axis=1)
    centres, radii = centres[box], radii[box]
    if not len(centres):
        return np.zeros(len(q), bool)
    d2 = np.sum((q[:, None, :] - centres[None]) ** 2, axis=2)
    lim = q_radius[:, None] + radii[None] + gap
    return np.any(d2 < lim * lim, axis=1)
