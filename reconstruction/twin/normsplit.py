"""Touching leaves that grew into one blade region: split a region in two when it is two
blades by one of four tests, tried in turn on the region's own voxels (so a stem or a leaf
beside it does not tilt the normals):

1. crease — two-means on its normals gives two large connected groups ≥ 25° apart.  A single
   blade bends smoothly: its halves differ by ≤ 18° on the eight presets' leaves (three
   sampling seeds).  Limitation: a blade bent through more than ~50° is split too (none on
   the presets).
2. V — its outline is not one blade's (solidity below the one-leaf bound of :mod:`attach`),
   its normal groups are ≥ 12° apart and each group is one blade by its outline.
3. two lobes — its outline is not one blade's and a normalised cut (Fiedler vector) of its
   voxel graph gives two lobes that are, on average, single blades by their outline (two
   leaves overlapping: the overlap looks thick, is not blade, and leaves a narrow bridge).
4. bottleneck — whatever its outline: some cut along the Fiedler order crosses far fewer
   links than a cut across the narrower part would (two blades touching along a short seam).
   Measured on the presets' blade regions (best cut, links per voxel of the narrower part's
   width): single blades ≥ 2.9 (reconstructed), ≥ 3.7 (sampled); touching pairs 0.5–1.5,
   a few 2.2–3.0.  Only on dense surfaces (a sparse cloud's holes make narrow cuts).

Group labels are smoothed by a neighbour vote before the outlines are judged.
"""

from __future__ import annotations

import numpy as np
from scipy.cluster.vq import kmeans2
from scipy.spatial import cKDTree

from reconstruction.twin import segment
from reconstruction.twin.attach import ONE_LEAF_SOLIDITY
from reconstruction.twin.features import ball_pca

MIN_ANGLE = np.deg2rad(25.0)  # mean normals of the two groups differ at least this much
MIN_PART_VOXELS = 40  # each group is a leaf-sized sheet (≈ 2.5 cm² at 2.5 mm voxels)
MIN_V_ANGLE = np.deg2rad(12.0)  # the same for a region whose outline is two blades' (a V)
MIN_CONNECTED = 0.9  # the group's largest connected piece holds this share of it
SMOOTH_RADIUS = 0.006  # m, neighbours in the label vote
SMOOTH_ITERATIONS = 4
TIDY_MAIN = 0.6  # share of a group its main connected piece must hold to be tidied
BOTTLENECK = 2.4  # links a cut crosses per voxel of the narrower part's width, at most
# ... counted only on a dense surface: a region whose voxels have fewer links on average has
# narrow cuts everywhere between its holes (sampled plants at 0.2 points/mm²: 6.5–6.9; a flat
# blade at 0.2/mm²: 8.4, best cut 1.1; at 0.3/mm²: 10.9, 3.5); rendered reconstructions'
# regions 8.2–11.5 (the gate at 9 changes none of their twins' figures), 1 point/mm² 12–13
BOTTLENECK_MIN_LINKS = 9.0


def split_by_normals(vc: segment.VoxelCloud, reg: np.ndarray) -> np.ndarray:
    """``reg`` with each region that is two blades by the tests below split in two (once:
    testing the parts again split single blades on the presets)."""
    out = reg.copy()
    nxt = int(reg.max()) + 1 if len(reg) and reg.max() >= 0 else 0
    todo = [np.nonzero(reg == r)[0] for r in np.unique(reg[reg >= 0])]
    while todo:
        vi = todo.pop()
        if len(vi) < 2 * MIN_PART_VOXELS:
            continue
        lab = _two(vc, vi)
        if lab is None:
            continue
        out[vi[lab == 1]] = nxt
        nxt += 1
    return out


def _two(vc: segment.VoxelCloud, vi: np.ndarray) -> np.ndarray | None:
    """The first test's split whose two parts are each connected (a crease split that cuts
    one blade across leaves a disconnected part; the next test may still find the seam)."""
    for test in (two_groups, v_groups, two_lobes, bottleneck):
        lab = test(vc.centres[vi])
        if lab is None:
            continue
        lab = _tidy(vc, vi, lab)
        if all(_connected(vc, vi[lab == k]) for k in (0, 1)):
            return lab
    return None


def _tidy(vc: segment.VoxelCloud, vi: np.ndarray, lab: np.ndarray) -> np.ndarray:
    """Pieces of a group cut off from its main piece (a strip of the other blade's edge
    whose normals turned) go to the other group, if the main piece holds ≥ TIDY_MAIN of it."""
    lab = lab.copy()
    for k in (0, 1):
        sel = np.nonzero(lab == k)[0]
        if not len(sel):
            continue
        mask = np.zeros(len(vc.centres), bool)
        mask[vi[sel]] = True
        piece = segment.components(len(mask), vc.pairs, nodes=mask)[vi[sel]]
        cnt = np.bincount(piece)
        if cnt.max() < len(sel) and cnt.max() >= TIDY_MAIN * len(sel):
            lab[sel[piece != cnt.argmax()]] = 1 - k
    return lab


def _normal_groups(centres: np.ndarray) -> tuple[np.ndarray, float, float]:
    _, evec, _, _ = ball_pca(centres, segment.BALL)
    n = evec[:, :, 2]
    n0 = np.linalg.svd(centres - centres.mean(0), full_matrices=False)[2][2]
    n = n * np.where(n @ n0 < 0, -1.0, 1.0)[:, None]
    cent, lab = kmeans2(n, 2, seed=np.random.default_rng(0), minit="++")
    cent = cent / np.maximum(np.linalg.norm(cent, axis=1, keepdims=True), 1e-12)
    ang = float(np.arccos(np.clip(cent[0] @ cent[1], -1.0, 1.0)))
    # the share of normals in the middle third between the two means: a crease leaves few
    # there (≈ 0.03), a smooth bend ≈ 0.16 — reported, not used: the presets' merged pair
    # (one of them a curved 14 cm blade) does not pass a crease test that keeps bends whole
    a0 = np.arccos(np.clip(n @ cent[0], -1.0, 1.0))
    a1 = np.arccos(np.clip(n @ cent[1], -1.0, 1.0))
    t = a0 / np.maximum(a0 + a1, 1e-12)
    return _smooth_labels(centres, lab), ang, float(np.mean((t > 1 / 3) & (t < 2 / 3)))


def _smooth_labels(centres: np.ndarray, lab: np.ndarray) -> np.ndarray:
    """Majority vote over SMOOTH_RADIUS neighbours, a few times: per-voxel normals are noisy,
    and a speckled group has holes that spoil its outline."""
    pr = cKDTree(centres).query_pairs(SMOOTH_RADIUS, output_type="ndarray")
    v = 2.0 * lab - 1.0
    for _ in range(SMOOTH_ITERATIONS):
        s = v.copy()
        np.add.at(s, pr[:, 0], v[pr[:, 1]])
        np.add.at(s, pr[:, 1], v[pr[:, 0]])
        v = np.where(s >= 0, 1.0, -1.0)
    return (v > 0).astype(np.int64)


def two_groups(centres: np.ndarray) -> np.ndarray | None:
    """0/1 per voxel if its normals form two groups MIN_ANGLE apart, each large; else None."""
    lab, ang, _ = _normal_groups(centres)
    if min(np.bincount(lab, minlength=2)) < MIN_PART_VOXELS or ang < MIN_ANGLE:
        return None
    return lab


def v_groups(centres: np.ndarray) -> np.ndarray | None:
    """0/1 per voxel for a region that is not one blade by its outline (solidity below the
    one-leaf bound: two blades meeting in a V) whose normals form two groups at least
    MIN_V_ANGLE apart, each of which is one blade by its outline; else None."""
    if segment.solidity(centres) >= ONE_LEAF_SOLIDITY:
        return None
    lab, ang, _ = _normal_groups(centres)
    if min(np.bincount(lab, minlength=2)) < MIN_PART_VOXELS or ang < MIN_V_ANGLE:
        return None
    if min(segment.solidity(centres[lab == k]) for k in (0, 1)) < ONE_LEAF_SOLIDITY:
        return None
    return lab


def two_lobes(centres: np.ndarray) -> np.ndarray | None:
    """0/1 per voxel for a region that is not one blade by its outline and whose graph is two
    lobes joined by a narrow bridge (two blades touching along an edge, or overlapping where
    the overlap itself looks thick and is not blade): the sign of the Fiedler vector of the
    region's normalised graph Laplacian (a normalised cut), kept only if the lobes are, on
    average, single blades by their outline; else None."""
    if len(centres) < 2 * MIN_PART_VOXELS or segment.solidity(centres) >= ONE_LEAF_SOLIDITY:
        return None
    fv = _fiedler(centres)
    if fv is None:
        return None
    lab = _smooth_labels(centres, (fv[1] > 0).astype(np.int64))
    size = np.bincount(lab, minlength=2)
    if size.min() < MIN_PART_VOXELS:
        return None
    sol = np.array([segment.solidity(centres[lab == k]) for k in (0, 1)])
    if (sol * size).sum() / size.sum() < ONE_LEAF_SOLIDITY:  # the lobes, on average, are
        return None  # single blades by their outline (a petiole stub may stay on one)
    return lab


def _fiedler(centres: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The region's voxel links (E, 2) and the Fiedler vector of its normalised graph
    Laplacian (None if ARPACK fails)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import laplacian
    from scipy.sparse.linalg import ArpackNoConvergence, eigsh

    n = len(centres)
    pr = cKDTree(centres).query_pairs(segment.LINK, output_type="ndarray")
    g = coo_matrix((np.ones(len(pr)), (pr[:, 0], pr[:, 1])), shape=(n, n))
    lap = laplacian((g + g.T).tocsr().astype(float), normed=True)
    try:
        # a seeded start vector: ARPACK's own is random, so the same cloud split differently
        # from run to run (a resumed run's twin differed from the uninterrupted one's)
        v0 = np.random.default_rng(n).uniform(0.5, 1.5, n)
        _, vec = eigsh(lap, k=2, sigma=-1e-3, which="LM", v0=v0)
    except (ArpackNoConvergence, RuntimeError):
        return None
    return pr, vec[:, 1]


def bottleneck(centres: np.ndarray) -> np.ndarray | None:
    """0/1 per voxel for a region with a narrow neck: of the cuts along its Fiedler order
    (each part ≥ MIN_PART_VOXELS), the one crossing fewest links per voxel of the narrower
    part's width (4 standard deviations across its PCA plane's minor axis), if that is at
    most BOTTLENECK and the region is dense (BOTTLENECK_MIN_LINKS); else None."""
    neck = narrowest_cut(centres)
    if neck is None or neck[0] > BOTTLENECK:
        return None
    return neck[1]


def narrowest_cut(centres: np.ndarray, min_links: float | None = None
                  ) -> tuple[float, np.ndarray] | None:
    """(links per voxel of width, 0/1 per voxel) of the narrowest cut along the Fiedler order
    (see :func:`bottleneck`); None for a small region, one with fewer than ``min_links``
    links per voxel on average (default BOTTLENECK_MIN_LINKS), or if ARPACK fails."""
    n = len(centres)
    if n < 2 * MIN_PART_VOXELS:
        return None
    fv = _fiedler(centres)
    if fv is None:
        return None
    pr, f = fv
    if 2.0 * len(pr) / n < (BOTTLENECK_MIN_LINKS if min_links is None else min_links):
        return None
    order = np.argsort(f, kind="stable")
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n)
    lo = np.minimum(rank[pr[:, 0]], rank[pr[:, 1]])
    hi = np.maximum(rank[pr[:, 0]], rank[pr[:, 1]])
    # links cut when the first t voxels of the order form one part: lo < t ≤ hi
    step = np.zeros(n + 1)
    np.add.at(step, lo + 1, 1.0)
    np.add.at(step, hi + 1, -1.0)
    cut = np.cumsum(step)
    x = centres[order] - centres.mean(0)
    s1 = np.concatenate([np.zeros((1, 3)), np.cumsum(x, 0)])
    s2 = np.concatenate([np.zeros((1, 3, 3)), np.cumsum(x[:, :, None] * x[:, None, :], 0)])
    t = np.arange(MIN_PART_VOXELS, n - MIN_PART_VOXELS + 1)

    def minor_sd(cnt, a, b):  # the second standard deviation of a part from its sums
        mu = a / cnt[:, None]
        cov = b / cnt[:, None, None] - mu[:, :, None] * mu[:, None, :]
        return np.sqrt(np.clip(np.linalg.eigvalsh(cov)[:, 1], 0.0, None))

    w = np.minimum(minor_sd(t.astype(float), s1[t], s2[t]),
                   minor_sd((n - t).astype(float), s1[n] - s1[t], s2[n] - s2[t])) * 4.0
    ratio = cut[t] / np.maximum(w / segment.VOXEL, 1e-9)
    k = int(np.argmin(ratio))
    lab = np.zeros(n, np.int64)
    lab[order[t[k]:]] = 1
    return float(ratio[k]), lab


def _connected(vc: segment.VoxelCloud, vox: np.ndarray) -> bool:
    mask = np.zeros(len(vc.centres), bool)
    mask[vox] = True
    lab = segment.components(len(mask), vc.pairs, nodes=mask)[vox]
    return np.bincount(lab).max() >= MIN_CONNECTED * len(vox)
