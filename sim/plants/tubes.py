"""Tubes along curves and surfaces of revolution: stems, petioles, pot and soil.

All meshes are closed or one-sided with outward (counter-clockwise seen from outside) winding
and carry ``uv`` in metres (along, around), so plain materials get seam-free noise.
"""

from __future__ import annotations

import numpy as np

from sim.plants.model import Mesh


def bezier(p0, p1, p2, p3, n: int) -> np.ndarray:
    """``n`` points of the cubic Bézier with control points ``p0..p3``."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    return ((1 - t) ** 3 * p0 + 3 * (1 - t) ** 2 * t * p1 + 3 * (1 - t) * t**2 * p2
            + t**3 * p3)


def _frames(c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit tangents and parallel-transported normals/binormals along polyline ``c``."""
    t = np.gradient(c, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ref = np.array([1.0, 0.0, 0.0]) if abs(t[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    n = np.empty_like(t)
    n_prev = np.cross(t[0], ref)
    for i in range(len(c)):
        v = n_prev - np.dot(n_prev, t[i]) * t[i]
        n_prev = v / np.linalg.norm(v)
        n[i] = n_prev
    return t, n, np.cross(t, n)


def tube(centre: np.ndarray, radii, sides: int = 8) -> Mesh:
    """Closed tube of ``sides`` facets around polyline ``centre`` with per-point ``radii``."""
    c = np.asarray(centre, dtype=np.float64)
    r = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(c),))
    t, n, b = _frames(c)
    th = np.linspace(0.0, 2 * np.pi, sides + 1)  # seam duplicated for uv
    ring = np.cos(th)[None, :, None] * n[:, None] + np.sin(th)[None, :, None] * b[:, None]
    verts = (c[:, None] + r[:, None, None] * ring).reshape(-1, 3)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    uv = np.stack(np.broadcast_arrays(s[:, None], r[:, None] * th[None]), -1).reshape(-1, 2)
    m = sides + 1
    i, k = np.meshgrid(np.arange(len(c) - 1), np.arange(sides), indexing="ij")
    a, a1, b1, b0 = i * m + k, i * m + k + 1, (i + 1) * m + k + 1, (i + 1) * m + k
    faces = np.concatenate([np.stack([a, a1, b1], -1).reshape(-1, 3),
                            np.stack([a, b1, b0], -1).reshape(-1, 3)])
    # end caps: a centre vertex each, fans facing -t at the start and +t at the end
    nv = len(verts)
    verts = np.concatenate([verts, c[:1], c[-1:]])
    uv = np.concatenate([uv, [[0.0, 0.0], [s[-1], 0.0]]])
    kk = np.arange(sides)
    last = (len(c) - 1) * m
    caps = np.concatenate([np.stack([np.full(sides, nv), kk + 1, kk], 1),
                           np.stack([np.full(sides, nv + 1), last + kk, last + kk + 1], 1)])
    return Mesh(verts, np.concatenate([faces, caps]), uv)


def revolve(profile: np.ndarray, segments: int = 64) -> Mesh:
    """Surface of revolution of the (r, z) ``profile`` about z; outward where the profile runs
    out along the bottom, up the outside and back in across the top (material on its left)."""
    prof = np.asarray(profile, dtype=np.float64)
    th = np.linspace(0.0, 2 * np.pi, segments + 1)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(prof, axis=0), axis=1))])
    verts, uv, rings = [], [], []
    start = 0
    for (r, z), s in zip(prof, arc, strict=True):
        if r <= 0.0:
            verts.append([[0.0, 0.0, z]])
            uv.append([[0.0, s]])
            rings.append(np.full(segments + 1, start))
            start += 1
        else:
            verts.append(np.stack([r * np.cos(th), r * np.sin(th), np.full_like(th, z)], 1))
            uv.append(np.stack([r * th, np.full_like(th, s)], 1))
            rings.append(start + np.arange(segments + 1))
            start += segments + 1
    faces = []
    for j in range(len(prof) - 1):
        p, q = rings[j], rings[j + 1]
        k = np.arange(segments)
        faces.append(np.stack([p[k], p[k + 1], q[k + 1]], 1))
        faces.append(np.stack([p[k], q[k + 1], q[k]], 1))
    f = np.concatenate(faces)
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    return Mesh(np.concatenate(verts), f, np.concatenate(uv))
