"""Split the plant's points (pot and soil removed) into leaf blades and stem/petiole tubes.

Method, and why: on a voxel-thinned cloud (even density), the covariance of a 8 mm ball is
flat for a blade (λ3 ≪ λ2) and round or line-like for a stem or petiole (λ3 ~ λ2, or
λ2 ≪ λ1).  Blade voxels are grouped by connectivity with a normal-agreement condition, so
two blades that touch at an angle stay apart, and blades are cut from the tubes they join.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from reconstruction.twin.features import ball_pca, voxelize

VOXEL = 0.0025  # m
BALL = 0.008  # m, the scale at which blade and tube are told apart (clean clouds)
CLEAN_SPREAD = 0.0006  # m, the surface spread of a cloud with ~1 mm noise at this scale
BALL_PER_SPREAD = 4.0  # m of ball per m of extra spread
MAX_BALL = 0.014  # m
FLAT = 0.25  # λ3/λ2 below this: flat
SPREAD = 0.05  # λ2/λ1 above this: two-dimensional
NORMAL_COS = np.cos(np.deg2rad(30.0))  # neighbouring blade voxels' normals agree this well
LINK = 1.8 * VOXEL  # voxels closer than this are neighbours (26-neighbourhood)
MIN_LEAF_VOXELS = 6


@dataclass
class VoxelCloud:
    centres: np.ndarray  # (V, 3)
    colors: np.ndarray | None
    point_voxel: np.ndarray  # (n,) voxel of each plant point
    counts: np.ndarray  # (V,) points per voxel
    evals: np.ndarray  # (V, 3)
    normals: np.ndarray  # (V, 3)
    axes: np.ndarray  # (V, 3) main direction of the ball
    sheet: np.ndarray  # (V,) bool
    pairs: np.ndarray  # (E, 2) neighbour pairs at LINK


def voxel_features(points: np.ndarray, colors: np.ndarray | None) -> VoxelCloud:
    cen, col, inv, cnt = voxelize(points, VOXEL, colors)
    tree = cKDTree(cen)
    ev, evec, _, _ = ball_pca(cen, BALL, pairs=tree.query_pairs(BALL, output_type="ndarray"))
    spread = float(np.median(np.sqrt(ev[:, 2]))) if len(ev) else 0.0
    ball = float(np.clip(BALL + BALL_PER_SPREAD * (spread - CLEAN_SPREAD), BALL, MAX_BALL))
    sheet = _sheet(ev)
    if ball > BALL * 1.05:  # a noisy cloud: a wider ball keeps blades flat against the noise
        ev0, evec0, sheet0 = ev, evec, sheet
        ev, evec, _, _ = ball_pca(cen, ball, pairs=tree.query_pairs(ball, output_type="ndarray"))
        sheet = _sheet(ev)
        # ... but it also spans two blades stacked closer than its radius, or a blade and
        # the stem beside it, and sees no sheet there.  Noise only makes a sheet look
        # thicker, so a voxel flat at the base ball is a sheet whatever the noise: it keeps
        # its base-ball geometry (the spread's median is often a stem's, not the noise)
        keep = sheet0 & ~sheet
        ev[keep], evec[keep] = ev0[keep], evec0[keep]
        sheet |= sheet0
    pairs = tree.query_pairs(LINK, output_type="ndarray")
    return VoxelCloud(cen, col, inv, cnt, ev, evec[:, :, 2], evec[:, :, 0], sheet, pairs)


def _sheet(ev: np.ndarray) -> np.ndarray:
    """Flat (λ3/λ2 < FLAT) and two-dimensional (λ2/λ1 > SPREAD) balls."""
    r32 = ev[:, 2] / np.maximum(ev[:, 1], 1e-12)
    r21 = ev[:, 1] / np.maximum(ev[:, 0], 1e-12)
    return (r32 < FLAT) & (r21 > SPREAD)


def components(n: int, pairs: np.ndarray, keep_edge: np.ndarray | None = None,
               nodes: np.ndarray | None = None) -> np.ndarray:
    """Connected-component label per node (−1 for nodes outside ``nodes``)."""
    if keep_edge is not None:
        pairs = pairs[keep_edge]
    if nodes is not None:
        pairs = pairs[nodes[pairs[:, 0]] & nodes[pairs[:, 1]]]
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    if nodes is not None:
        lab = np.where(nodes, lab, -1)
    return lab


def blade_regions(vc: VoxelCloud) -> np.ndarray:
    """Voxel → blade region id (0..K−1), −1 for tube voxels and specks."""
    n = len(vc.centres)
    pr = vc.pairs
    agree = np.abs((vc.normals[pr[:, 0]] * vc.normals[pr[:, 1]]).sum(1)) > NORMAL_COS
    lab = components(n, pr, agree, vc.sheet)
    return _relabel_big(lab, MIN_LEAF_VOXELS)


def _relabel_big(lab: np.ndarray, min_size: int) -> np.ndarray:
    out = np.full(len(lab), -1)
    ok = lab >= 0
    if not ok.any():
        return out
    ids, counts = np.unique(lab[ok], return_counts=True)
    big = ids[counts >= min_size]
    remap = {int(b): k for k, b in enumerate(big)}
    out[ok] = [remap.get(int(v), -1) for v in lab[ok]]
    return out


CREASE = 8.0  # extra cost per unit of normal disagreement (1 − |n·n|) when splitting
OUTWARD_SLACK = 0.01  # m  # m: petiole ends closer than this are taken as one


def split_by_seeds(vc: VoxelCloud, reg: np.ndarray, seeds_xyz: dict[int, np.ndarray],
                   reach: float) -> np.ndarray:
    """Blade regions that two or more petioles end at are two or more touching leaves: split
    each such region by the geodesic Voronoi cells of its petiole ends, with creases (where
    the normals turn) made costly so that the cut follows the seam between the blades."""
    from scipy.sparse.csgraph import dijkstra

    out = reg.copy()
    nxt = int(reg.max()) + 1 if len(reg) else 0
    for r, tips in seeds_xyz.items():
        vi = np.nonzero(reg == r)[0]
        # petioles bring blades out from the plant's axis: an end beyond the blade's centre
        # (from the axis) is something else touching it (another blade's tip, a fold)
        r_c = float(np.hypot(*vc.centres[vi, :2].mean(0)))
        tips = [t for t in tips if np.hypot(t[0], t[1]) < r_c + OUTWARD_SLACK]
        if len(tips) < 2 or len(vi) < 2 * MIN_LEAF_VOXELS:
            continue
        local = -np.ones(len(reg), dtype=np.int64)
        local[vi] = np.arange(len(vi))
        e = vc.pairs[(local[vc.pairs[:, 0]] >= 0) & (local[vc.pairs[:, 1]] >= 0)]
        a, b = local[e[:, 0]], local[e[:, 1]]
        ln = np.linalg.norm(vc.centres[e[:, 0]] - vc.centres[e[:, 1]], axis=1)
        dis = 1.0 - np.abs((vc.normals[e[:, 0]] * vc.normals[e[:, 1]]).sum(1))
        w = ln * (1.0 + CREASE * dis / (1.0 - NORMAL_COS)) + 1e-9
        g = coo_matrix((w, (a, b)), shape=(len(vi), len(vi))).tocsr()
        src = [int(np.argmin(np.linalg.norm(vc.centres[vi] - t, axis=1))) for t in tips]
        src = [s for s, t in zip(src, tips, strict=True)
               if np.linalg.norm(vc.centres[vi[s]] - t) <= reach]
        if len(set(src)) < 2:
            continue
        d = dijkstra(g, directed=False, indices=sorted(set(src)))
        cell = np.argmin(d, axis=0)
        sizes = np.bincount(cell, minlength=len(d))
        if (sizes < MIN_LEAF_VOXELS).any():
            continue
        for k in range(1, len(d)):
            out[vi[cell == k]] = nxt
            nxt += 1
    return out


def solidity(points: np.ndarray) -> float:
    """Area of the region's surface over the area of its convex hull, both in its PCA plane:
    near 1 for one leaf, lower for two leaves that meet in a V."""
    from scipy.spatial import ConvexHull, Delaunay, QhullError

    if len(points) < 4:
        return 1.0
    c = points.mean(0)
    uv = (points - c) @ np.linalg.svd(points - c, full_matrices=False)[2][:2].T
    try:
        tri = Delaunay(uv).simplices
        hull = ConvexHull(uv).volume
    except QhullError:
        return 1.0
    t = uv[tri]
    e = np.max([np.linalg.norm(t[:, i] - t[:, (i + 1) % 3], axis=1) for i in range(3)], axis=0)
    t = t[e <= 3.0 * VOXEL]
    area = 0.5 * np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                        - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1])).sum()
    return float(area / max(hull, 1e-12))
