"""Small leaves at the ends of tubes: blades too small (≈ 1–1.5 cm) for the 8 mm ball to see
as flat — it sees their petiole or the stem beside them too — so they end up as the last
nodes of a tube skeleton chain.

Why this test: where a chain ends, a petiole or stem stub is a line (its points spread in one
direction), a stem's apex is a round blob (spread alike in two directions and not thin), a
small blade is an elongated sheet (two directions, one clearly longer, thin in the third).
The nodes of a chain with no children, past the fork it leaves from, that touch no larger
blade, together with any speck of blade next to them, are handed to the blades when their
points have that shape; the detector then judges them like any other blade region.
"""

from __future__ import annotations

import numpy as np

from reconstruction.twin import segment

MIN_POINTS = 20  # a small blade needs this many points
MIN_EXTENT, MAX_EXTENT = 0.008, 0.03  # m along its longest axis
MAX_FLAT = 0.5  # sqrt(λ3/λ2): thinner than it is wide (1 mm noise on a 4 mm blade ≈ 0.45)
MIN_WIDE, MAX_WIDE = 0.25, 0.55  # sqrt(λ2/λ1): not a line (petiole), not round (apex)
SPECK_VOXELS = 12  # blade regions this small next to the tip are part of it; a larger one
# next to it means the chain end is a petiole reaching its blade (or a blade's own edge)


def tip_blades(vc: segment.VoxelCloud, sk, reg: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``reg`` with the chain tips that are small blades turned into new blade regions."""
    out = reg.copy()
    if not sk.chains:
        return out
    nxt = int(reg.max()) + 1 if len(reg) and reg.max() >= 0 else 0
    sizes = np.bincount(reg[reg >= 0], minlength=max(nxt, 1))
    for vox in candidates(vc, sk, reg, sizes):
        if is_small_blade(points[np.isin(vc.point_voxel, vox)]):
            out[vox] = nxt
            nxt += 1
    return out


def candidates(vc, sk, reg, sizes) -> list[np.ndarray]:
    """Voxels of each chain end past its fork (with the blade specks beside it)."""
    out = []
    for ch in sk.chains:
        if ch.children or ch.parent is None or len(ch.nodes) < 2:
            continue
        vox = np.nonzero(np.isin(sk.voxel_node, ch.nodes[1:]))[0]
        if not len(vox):
            continue
        beside = _regions_beside(vc, reg, vox)
        if (sizes[beside] > SPECK_VOXELS).any():
            continue  # a petiole ending at its blade, or a leaf's edge: not a leaf of its own
        out.append(np.union1d(vox, np.nonzero(np.isin(reg, beside))[0]))
    return out


def _regions_beside(vc, reg, vox) -> np.ndarray:
    """Blade regions with a voxel next to ``vox``."""
    mark = np.zeros(len(reg), bool)
    mark[vox] = True
    pr = vc.pairs
    e = pr[mark[pr[:, 0]] ^ mark[pr[:, 1]]]
    other = np.where(mark[e[:, 0]], e[:, 1], e[:, 0])
    r = np.unique(reg[other])
    return r[r >= 0]


def shape(pts: np.ndarray) -> tuple[float, float, float]:
    """(extent m, sqrt(λ3/λ2), sqrt(λ2/λ1)) of a point set."""
    p = pts - pts.mean(0)
    _, sv, vt = np.linalg.svd(p, full_matrices=False)
    ev = sv ** 2 / len(p)
    return (float(np.ptp(p @ vt[0])), float(np.sqrt(ev[2] / max(ev[1], 1e-18))),
            float(np.sqrt(ev[1] / max(ev[0], 1e-18))))


def is_small_blade(pts: np.ndarray) -> bool:
    """An elongated, thin patch of small-leaf size."""
    if len(pts) < MIN_POINTS:
        return False
    extent, flat, wide = shape(pts)
    return (MIN_EXTENT <= extent <= MAX_EXTENT and flat <= MAX_FLAT
            and MIN_WIDE <= wide <= MAX_WIDE)
