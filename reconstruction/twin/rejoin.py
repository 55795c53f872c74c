"""Blade cells that are one blade after all: join them back.

:func:`attach.split_touching` cuts a blade region at the geodesic Voronoi boundary between the
petiole ends that reach it.  On reconstructed surfaces tube pieces that are no petiole's end
reach blades too (a midrib ridge or a fold read as tube, another leaf's petiole passing
beneath), and a single blade is cut in two or more.  A cut between two blades shows as a neck
(the seam is short against the blades' width) or a crease (their planes meet at an angle); a
cut through one blade shows neither: the surface runs on across it, and the seam crosses the
blade's whole width.  So two adjacent cells of one region are joined when their union has no
neck by :mod:`normsplit`'s bottleneck measure and their planes beside the seam differ by less
than its crease angle — the same two tests, with the same bounds, that split touching blades
which no petiole tells apart.  It runs again after :mod:`normsplit`, for a cell's part that
normsplit took from the blade beyond it, but never joins two cells normsplit separated.

Measured on the cuts the petiole ends made on the eight presets (96-view reconstructions,
sampled plants at the preset seeds and at seed 0): cuts between two leaves have a union whose
narrowest cut is ≤ 2.2 links per voxel of width (one at 2.2 with planes 50° apart); cuts
through one leaf ≥ 2.5, planes ≤ 15° apart (one at 0.2: two cells bridged by a few links,
joined through a third cell).  The neck is measured on sparse unions too (normsplit's density
gate is for splitting): pepper-3 121's two halves, 8.7 links per voxel, read 3.9 and join.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from reconstruction.twin import normsplit, segment

SEAM_REACH = 0.01  # m: the voxels this close to the seam give each side's plane there
MIN_SIDE_VOXELS = 5  # a side with fewer voxels beside the seam has no plane to compare


def join_cells(vc: segment.VoxelCloud, before: np.ndarray, after: np.ndarray,
               apart: np.ndarray | None = None) -> np.ndarray:
    """``after`` (a split of the regions of ``before``) with the cells of each region that
    are one blade joined again; cells of different regions are never joined, nor cells
    whose voxels share an ``apart`` label (a split made by another test, kept)."""
    out = after.copy()
    for r in np.unique(before[before >= 0]):
        vi = np.nonzero(before == r)[0]
        cells = np.unique(after[vi])
        cells = cells[cells >= 0]
        if len(cells) < 2:
            continue
        _join_region(vc, vi, out, apart)
    return out


def _join_region(vc: segment.VoxelCloud, vi: np.ndarray, out: np.ndarray,
                 apart: np.ndarray | None) -> None:
    """Join, in ``out``, the cells over voxels ``vi`` that pass :func:`one_blade`, largest
    seams first, until no pair does."""
    changed = True
    while changed:  # after a join, the grown cell's seams are judged again
        changed = False
        for a, b in _seams(vc, vi, out):
            va, vb = vi[out[vi] == a], vi[out[vi] == b]
            if apart is not None and np.intersect1d(apart[va], apart[vb]).size:
                continue
            if one_blade(vc, va, vb):
                out[vb] = a
                changed = True
                break


def _seams(vc: segment.VoxelCloud, vi: np.ndarray, lab: np.ndarray) -> list[tuple[int, int]]:
    """Pairs of cells (a < b) over ``vi`` with links between them, most links first."""
    mark = np.full(len(vc.centres), -1)
    mark[vi] = lab[vi]
    pr = vc.pairs
    la, lb = mark[pr[:, 0]], mark[pr[:, 1]]
    x = (la >= 0) & (lb >= 0) & (la != lb)
    if not x.any():
        return []
    pair = np.sort(np.stack([la[x], lb[x]], 1), axis=1)
    uniq, cnt = np.unique(pair, axis=0, return_counts=True)
    return [(int(a), int(b)) for a, b in uniq[np.argsort(-cnt, kind="stable")]]


def one_blade(vc: segment.VoxelCloud, va: np.ndarray, vb: np.ndarray) -> bool:
    """Whether two adjacent cells (voxel indices) are one blade: their union has no neck
    (its narrowest cut crosses more than normsplit.BOTTLENECK links per voxel of width) and
    their planes beside the seam are less than normsplit.MIN_ANGLE apart.  A union too small
    for the neck measure stays split.  A sparse one is measured all the same: its holes make
    narrow cuts (they can only hide that the surface runs on, never invent it), so on a
    sparse union the test errs towards keeping the cells apart, the safe side for a join."""
    cut = normsplit.narrowest_cut(vc.centres[np.concatenate([va, vb])], min_links=0.0)
    if cut is None or cut[0] <= normsplit.BOTTLENECK:
        return False
    ang = seam_angle(vc, va, vb)
    return ang is not None and ang < normsplit.MIN_ANGLE


def seam_angle(vc: segment.VoxelCloud, va: np.ndarray, vb: np.ndarray) -> float | None:
    """Angle (rad) between the planes of the two cells' voxels within SEAM_REACH of their
    seam (the voxels with a link across it); None without a seam or enough voxels."""
    ma = np.zeros(len(vc.centres), bool)
    ma[va] = True
    mb = np.zeros(len(vc.centres), bool)
    mb[vb] = True
    pr = vc.pairs
    cross = pr[(ma[pr[:, 0]] & mb[pr[:, 1]]) | (mb[pr[:, 0]] & ma[pr[:, 1]])]
    if not len(cross):
        return None
    tree = cKDTree(vc.centres[np.unique(cross.ravel())])
    normals = []
    for v in (va, vb):
        near = v[tree.query(vc.centres[v], distance_upper_bound=SEAM_REACH)[0] < SEAM_REACH]
        if len(near) < MIN_SIDE_VOXELS:
            return None
        x = vc.centres[near] - vc.centres[near].mean(0)
        normals.append(np.linalg.svd(x, full_matrices=False)[2][2])
    return float(np.arccos(min(1.0, abs(float(normals[0] @ normals[1])))))
