"""Small geometric helpers the collision world needs: capsule frames, segment distances.

Why numpy here: the arm's self-collision is a handful of capsule pairs, which one vectorised
closest-points computation answers faster than that many FCL calls from Python.
"""

from __future__ import annotations

import numpy as np


def frame_z_along(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A 4×4 frame at the midpoint of ``a``–``b`` whose z axis points from ``a`` to ``b``
    (how FCL's capsules and cylinders are placed)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    z = b - a
    n = np.linalg.norm(z)
    z = np.array([0.0, 0.0, 1.0]) if n < 1e-12 else z / n
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = (a + b) / 2
    return T


def segment_distances(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Distances between segments ``p0–p1`` and ``q0–q1``: arrays (..., 3) that broadcast
    together (N × 3 each → (N,); rays (n, 1, 3) against capsules (1, k, 3) → (n, k)).

    Closest points by the clamped parametric method (Ericson, Real-Time Collision Detection 5.1.9).
    """
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a = (d1 * d1).sum(-1)
    e = (d2 * d2).sum(-1)
    f = (d2 * r).sum(-1)
    c = (d1 * r).sum(-1)
    b = (d1 * d2).sum(-1)
    eps = 1e-15
    denom = a * e - b * b
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.maximum(denom, eps), 0, 1), 0.0)
    s = np.where(a <= eps, 0.0, s)
    t = np.where(e > eps, (b * s + f) / np.maximum(e, eps), 0.0)
    # t out of [0, 1]: clamp it and recompute s
    t_c = np.clip(t, 0.0, 1.0)
    s = np.where((t < 0) | (t > 1),
                 np.where(a > eps, np.clip((t_c * b - c) / np.maximum(a, eps), 0, 1), 0.0), s)
    t = t_c
    cp = p0 + d1 * s[..., None]
    cq = q0 + d2 * t[..., None]
    return np.linalg.norm(cp - cq, axis=-1)


def point_segment_distances(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of points ``x`` (N, 3) to one segment ``a``–``b``."""
    ab = b - a
    L2 = float(ab @ ab)
    t = np.zeros(len(x)) if L2 < 1e-18 else np.clip((x - a) @ ab / L2, 0.0, 1.0)
    return np.linalg.norm(x - (a + t[:, None] * ab), axis=1)
