"""Leaf outlines and their flat triangulation.

An outline is given per half blade as an interval ``[inner(u), outer(u)]`` across the midrib
for every ``u`` along it (unit length, base at u = 0, tip at u = 1).  Simple blades (ovate,
lanceolate, elliptic) have ``inner = 0``; lobed blades (cordate, sagittate) have basal lobes
at ``u < 0`` whose cross-sections sit off the midrib, so the sinus stays open.  Meshing rows
of constant ``u`` and zipping neighbouring rows gives near-equilateral triangles whose flat
coordinates *are* the leaf's ``uv`` — no parametrisation error to account for later.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SHAPES = ("ovate", "lanceolate", "elliptic", "cordate", "sagittate")
LOBED = ("cordate", "sagittate")

# (a, b) ranges of the simple outline u^a (1-u)^b: a rounds the base, b sharpens the tip
_SIMPLE = {
    "ovate": ((0.50, 0.65), (0.95, 1.15)),
    "lanceolate": ((0.60, 0.80), (1.20, 1.50)),
    "elliptic": ((0.70, 0.85), (0.75, 0.95)),
}


@dataclass(frozen=True)
class Outline:
    """Half-blade outline of unit length; ``aspect`` = nominal width / length."""

    shape: str
    aspect: float
    a: float = 0.6  # simple: base exponent
    b: float = 1.0  # simple: tip exponent
    depth: float = 0.0  # lobed: lobes reach back to u = -depth
    widest: float = 0.1  # lobed: u of the widest point
    lobe: float = 0.5  # lobed: lateral position of the lobe bottom / tip, fraction of half-width
    taper: float = 1.0  # lobed: exponent of the taper from the widest point to the tip
    sinus: float = 1.0  # sagittate: exponent of the sinus edge

    @property
    def u_min(self) -> float:
        return -self.depth if self.shape in LOBED else 0.0

    def outer(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        hw = 0.5 * self.aspect
        if self.shape not in LOBED:
            um = self.a / (self.a + self.b)
            fmax = um**self.a * (1 - um) ** self.b
            x = np.clip(u, 0.0, 1.0)
            return hw * x**self.a * (1 - x) ** self.b / fmax
        vb = self.lobe * hw
        span = self.widest + self.depth
        s = np.clip((u + self.depth) / span, 0.0, 1.0)
        if self.shape == "cordate":
            base = vb + (hw - vb) * np.sqrt(np.clip(1 - (1 - s) ** 2, 0.0, 1.0))
        else:  # sagittate: straight-ish flank, pointed lobe
            base = vb + (hw - vb) * (1 - (1 - s) ** 2)
        t = np.clip((u - self.widest) / (1 - self.widest), 0.0, 1.0)
        tip = hw * np.cos(0.5 * np.pi * t) ** self.taper
        out = np.where(u <= self.widest, base, tip)
        return np.where(u >= 1.0, 0.0, out)

    def inner(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        if self.shape not in LOBED:
            return np.zeros_like(u)
        vb = self.lobe * 0.5 * self.aspect
        s = np.clip(-u / self.depth, 0.0, 1.0)  # 1 at the lobe bottom, 0 at the sinus
        if self.shape == "cordate":  # rounded lobe: vertical tangent at the bottom
            val = vb * (1 - np.sqrt(np.clip(1 - s, 0.0, 1.0)))
        else:
            val = vb * s**self.sinus
        return np.where(u < 0, val, 0.0)

    def unit_area(self, n: int = 4001) -> float:
        """Area of the whole (two-sided outline) blade at unit length."""
        u = np.linspace(self.u_min, 1.0, n)
        return float(2 * np.trapezoid(self.outer(u) - self.inner(u), u))


def random_outline(shape: str, aspect: float, rng: np.random.Generator) -> Outline:
    """A species-typical outline of ``shape`` with jittered proportions."""
    if shape in _SIMPLE:
        (a0, a1), (b0, b1) = _SIMPLE[shape]
        return Outline(shape, aspect, a=rng.uniform(a0, a1), b=rng.uniform(b0, b1))
    if shape == "cordate":
        return Outline(shape, aspect, depth=rng.uniform(0.14, 0.22),
                       widest=rng.uniform(0.08, 0.18), lobe=rng.uniform(0.45, 0.6),
                       taper=rng.uniform(0.9, 1.2))
    if shape == "sagittate":
        return Outline(shape, aspect, depth=rng.uniform(0.28, 0.38),
                       widest=rng.uniform(0.0, 0.08), lobe=rng.uniform(0.55, 0.75),
                       taper=rng.uniform(1.1, 1.4), sinus=rng.uniform(0.8, 1.1))
    raise ValueError(f"unknown leaf shape {shape!r}; valid: {', '.join(SHAPES)}")


def _zip_rows(ia: np.ndarray, va: np.ndarray, ib: np.ndarray, vb: np.ndarray) -> np.ndarray:
    """Triangles joining two parallel rows of vertices (ids ``ia``/``ib`` at ``v`` positions).

    Advancing along the row whose next segment has the lower midpoint is the shortest-diagonal
    rule for parallel rows, done for all steps at once by sorting the midpoints.
    """
    na, nb = len(ia), len(ib)
    if na + nb < 3:
        return np.zeros((0, 3), np.int64)
    ev = np.concatenate([0.5 * (va[1:] + va[:-1]), 0.5 * (vb[1:] + vb[:-1])])
    kind = np.concatenate([np.zeros(na - 1, bool), np.ones(nb - 1, bool)])
    order = np.argsort(ev, kind="stable")
    kind = kind[order]
    i = np.cumsum(~kind) - (~kind)
    j = np.cumsum(kind) - kind
    tri_a = np.stack([ia[i], ia[np.minimum(i + 1, na - 1)], ib[j]], 1)
    tri_b = np.stack([ia[i], ib[np.minimum(j + 1, nb - 1)], ib[j]], 1)
    return np.where(kind[:, None], tri_b, tri_a)


def _row_positions(outline: Outline, u0: float, u1: float, length: float, h: float) -> np.ndarray:
    """Row ``u`` values in [u0, u1], spaced ≈ ``h`` along the outline (not just along u)."""
    g = np.linspace(u0, u1, 2001)
    slope = np.maximum(np.abs(np.gradient(outline.outer(g), g)),
                       np.abs(np.gradient(outline.inner(g), g)))
    d = np.concatenate([[0.0], np.cumsum(np.sqrt(1 + slope[1:] ** 2) * np.diff(g))]) * length
    n = max(2, int(np.ceil(d[-1] / h)))
    return np.interp(np.linspace(0.0, d[-1], n + 1), d, g)


def _half_rows(outline: Outline, length: float, edge: float) -> list[tuple[float, np.ndarray]]:
    """Rows ``(u, v-values)`` of the half blade v ≥ 0, in metres, base row included."""
    h = edge * np.sqrt(3) / 2
    parts = []
    if outline.u_min < 0:
        parts.append(_row_positions(outline, outline.u_min, 0.0, length, h)[:-1])
    parts.append(_row_positions(outline, 0.0, 1.0, length, h))
    us = np.concatenate(parts)
    us[-1] = 1.0
    lo, hi = outline.inner(us) * length, outline.outer(us) * length
    rows = []
    for u, a, b in zip(us, lo, hi, strict=True):
        if b - a <= 1e-9 * length:
            rows.append((u * length, np.array([0.5 * (a + b)])))
        else:
            n = max(1, int(round((b - a) / edge)))
            rows.append((u * length, np.linspace(a, b, n + 1)))
    return rows


def flat_blade(outline: Outline, length: float, edge: float) -> tuple[np.ndarray, np.ndarray]:
    """Flat triangulation of the whole blade: ``uv`` (V, 2) metres, faces CCW in (u, v)."""
    rows = _half_rows(outline, length, edge)
    uv, ids, start = [], [], 0
    for u, vs in rows:
        uv.append(np.stack([np.full(len(vs), u), vs], 1))
        ids.append(np.arange(start, start + len(vs)))
        start += len(vs)
    right = np.concatenate(uv)
    faces = [_zip_rows(ids[k], rows[k][1], ids[k + 1], rows[k + 1][1])
             for k in range(len(rows) - 1)]
    f_right = np.concatenate(faces)
    # mirror to v ≤ 0, sharing the vertices on the midrib (v == 0 exactly)
    n = len(right)
    on_mid = right[:, 1] == 0.0
    remap = np.arange(n) + n - np.cumsum(on_mid)
    remap[on_mid] = np.nonzero(on_mid)[0]
    left = right[~on_mid] * [1.0, -1.0]
    all_uv = np.concatenate([right, left])
    f_left = remap[f_right][:, ::-1]
    f = np.concatenate([f_right, f_left])
    f = f[_signed_area(all_uv, f) != 0.0]
    flip = _signed_area(all_uv, f) < 0
    f[flip] = f[flip][:, ::-1]
    return all_uv, f


def _signed_area(uv: np.ndarray, f: np.ndarray) -> np.ndarray:
    a, b, c = uv[f[:, 0]], uv[f[:, 1]], uv[f[:, 2]]
    ab, ac = b - a, c - a
    return 0.5 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
