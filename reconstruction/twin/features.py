"""Local geometry on a voxel-thinned cloud: why voxels — scans and splat models are unevenly
dense, and fixed metric scales (a 1 cm ball) only mean the same thing at an even density.

``voxelize`` gives one centroid per occupied voxel and each point's voxel; ``ball_pca``
gives per-voxel eigenvalues/vectors of the neighbourhood covariance within a radius.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree


def cell_keys(points: np.ndarray, size: float) -> np.ndarray:
    """One int64 per point naming its grid cell, ordered as the (i, j, k) rows would sort
    (1-D ``np.unique`` is an order of magnitude faster than ``np.unique(axis=0)``)."""
    ijk = np.floor(points / size).astype(np.int64)
    if len(ijk) == 0:
        return np.zeros(0, np.int64)
    ijk -= ijk.min(0)
    span = ijk.max(0) + 1
    if float(span[0]) * float(span[1]) * float(span[2]) >= 2.0 ** 62:
        raise ValueError(f"cloud too large for a {size} m grid ({span} cells)")
    return (ijk[:, 0] * span[1] + ijk[:, 1]) * span[2] + ijk[:, 2]


def voxelize(points: np.ndarray, size: float, colors: np.ndarray | None = None):
    """(centroids (V,3), mean colours (V,3) or None, point→voxel index (n,), counts (V,))."""
    _, inv, counts = np.unique(cell_keys(points, size), return_inverse=True,
                               return_counts=True)
    inv = inv.ravel()
    cen = np.stack([np.bincount(inv, points[:, k]) for k in range(3)], 1) / counts[:, None]
    col = None
    if colors is not None:
        col = np.stack([np.bincount(inv, colors[:, k]) for k in range(3)], 1) / counts[:, None]
    return cen, col, inv, counts


def radius_graph(points: np.ndarray, r: float, tree: cKDTree | None = None):
    """Symmetric sparse adjacency (CSR) with Euclidean edge lengths, pairs closer than r."""
    tree = tree or cKDTree(points)
    pairs = tree.query_pairs(r, output_type="ndarray")
    n = len(points)
    if len(pairs) == 0:
        return coo_matrix((n, n)).tocsr(), pairs
    w = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1) + 1e-9
    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    return coo_matrix((np.concatenate([w, w]), (i, j)), shape=(n, n)).tocsr(), pairs


def ball_pca(points: np.ndarray, r: float, weights: np.ndarray | None = None,
             pairs: np.ndarray | None = None):
    """Per point: eigenvalues (n,3) descending and eigenvectors (n,3,3) (columns, same order)
    of the (weighted) covariance of the points within ``r`` (itself included), and counts."""
    n = len(points)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
    if pairs is None:
        pairs = cKDTree(points).query_pairs(r, output_type="ndarray")
    i = np.concatenate([np.arange(n), pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([np.arange(n), pairs[:, 1], pairs[:, 0]])
    wj = w[j]
    W = np.bincount(i, wj, minlength=n)
    S1 = np.stack([np.bincount(i, wj * points[j, k], minlength=n) for k in range(3)], 1)
    mu = S1 / W[:, None]
    S2 = np.empty((n, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            v = np.bincount(i, wj * points[j, a] * points[j, b], minlength=n) / W
            S2[:, a, b] = S2[:, b, a] = v
    cov = S2 - mu[:, :, None] * mu[:, None, :]
    evals, evecs = np.linalg.eigh(cov)
    evals = np.clip(evals[:, ::-1], 0.0, None)
    evecs = evecs[:, :, ::-1]
    counts = np.bincount(i, minlength=n)
    return evals, evecs, counts, mu
