"""How blades meet tubes: petiole ends, splitting blades that several petioles end at,
patches that are really a stem's surface, and which end of a blade is its base.

Works on the voxel cloud (:mod:`segment`) and the tube skeleton (:mod:`skeleton`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from reconstruction.twin import segment

PETIOLE_END = 0.008  # m: a tube tip this close to a blade is its petiole's end
ONE_LEAF_SOLIDITY = 0.75  # below: not one blade (lobed single blades here are ≥ 0.83)
MIN_PETIOLE_FORK = 0.01  # m: tubes that join nearer their tips than this are one petiole
MIN_TUBE_NODES = 10  # a tube structure this many level-set nodes long (5 cm) or more
AXIS_FLIP = 0.03  # m: a measured tip this much nearer the plant's axis than the base: flipped
STEM_SURFACE = 0.003  # m: blade patches this close to a stem's surface are stem


def split_touching(vc, reg, sk, tips) -> np.ndarray:
    """Hand each blade region the petiole ends that reach it; split those with several."""
    if not tips or not len(reg) or reg.max() < 0:
        return reg
    blade = np.nonzero(reg >= 0)[0]
    tree = cKDTree(vc.centres[blade])
    found: dict[int, list[int]] = {}
    for t in tips:
        d, j = tree.query(sk.node_xyz[t])
        if d <= PETIOLE_END:
            found.setdefault(int(reg[blade[j]]), []).append(t)
    ok = sk.voxel_node >= 0
    dsum = np.bincount(sk.voxel_node[ok], np.where(np.isfinite(sk.voxel_dist[ok]),
                                                   sk.voxel_dist[ok], 0.0),
                       minlength=len(sk.node_xyz))
    node_d = dsum / np.maximum(np.bincount(sk.voxel_node[ok], minlength=len(sk.node_xyz)), 1)
    seeds = {}
    for r, ts in found.items():
        # tips whose tubes join less than MIN_PETIOLE_FORK back are one frayed petiole end
        groups: list[list[int]] = []
        for t in ts:
            g = next((g for g in groups if any(fork_depth(sk, node_d, t, u)
                                               < MIN_PETIOLE_FORK for u in g)), None)
            if g is None:
                groups.append([t])
            else:
                g.append(t)
        if len(groups) == 1 and len(ts) > 1 and \
                segment.solidity(vc.centres[reg == r]) < ONE_LEAF_SOLIDITY:
            # one petiole by the fork rule, but not one blade by its outline (two blades
            # from one node that meet in a V): split at the two ends farthest apart
            a, b = max(((t, u) for t in ts for u in ts if t < u),
                       key=lambda tu: np.linalg.norm(sk.node_xyz[tu[0]] - sk.node_xyz[tu[1]]))
            groups = [[a], [b]]
        seeds[r] = [sk.node_xyz[g[0]] for g in groups]
    return segment.split_by_seeds(vc, reg, seeds, PETIOLE_END + segment.LINK)


def root_of(sk, node: int) -> int:
    while sk.node_parent[node] >= 0:
        node = int(sk.node_parent[node])
    return node


def fork_depth(sk, node_d: np.ndarray, a: int, b: int) -> float:
    """How far back along the skeleton (from the nearer tip) the tubes ending at nodes ``a``
    and ``b`` join; inf if they never do."""
    up = set()
    n = a
    while n >= 0:
        up.add(n)
        n = int(sk.node_parent[n])
    n = b
    while n >= 0 and n not in up:
        n = int(sk.node_parent[n])
    if n < 0:
        return float("inf")
    return float(min(node_d[a], node_d[b]) - node_d[n])


def tip_nearer_root(m, centres: np.ndarray, geo: np.ndarray) -> bool:
    """Whether the measured tip is closer to the stem's root along the plant than the base
    (then the base was picked at the wrong end: a tube passing the tip)."""
    if not np.isfinite(geo).any():
        return False
    tree = cKDTree(centres)
    gb, gt = geo[tree.query(m.base)[1]], geo[tree.query(m.tip)[1]]
    return bool(np.isfinite(gb) and np.isfinite(gt) and gt + 0.01 < gb)


def tip_nearer_axis(m) -> bool:
    """Whether the measured tip is nearer the plant's axis (W's z axis) than the base by more
    than AXIS_FLIP: a blade grows out from its stem, so its base was picked at the wrong end
    (a tube end under a drooping tip taken for its petiole's, or a base hint in the blade's
    middle that left the choice of end to chance).  On the presets' true leaves (eight
    presets, two seeds) every tip is farther out than its base, by ≥ 5 mm."""
    return float(np.hypot(*m.tip[:2])) + AXIS_FLIP < float(np.hypot(*m.base[:2]))


def petiole_end(blade: np.ndarray, sk, tips: list[int],
                node_order: np.ndarray | None = None) -> np.ndarray | None:
    """The tip of a tube that ends at this blade (a petiole ends where the blade begins):
    of the tips within PETIOLE_END of the blade, the one nearest the plant's root along the
    plant (``node_order``, geodesic distance per skeleton node), else the closest; None if
    no tip is that close.  Why the nearest along the plant: on reconstructed surfaces several
    tube ends reach one blade (a midrib ridge or a fold read as tube, a speck beside it);
    the petiole is the way in from the stem, and the others lie farther along."""
    if not tips:
        return None
    t = sk.node_xyz[tips]
    d, _ = cKDTree(blade).query(t)
    near = np.nonzero(d <= PETIOLE_END)[0]
    if not len(near):
        return None
    k = int(near[np.argmin(d[near])])
    if node_order is not None:
        o = node_order[np.asarray(tips)[near]]
        if np.isfinite(o).any():
            k = int(near[np.argmin(np.where(np.isfinite(o), o, np.inf))])
    return t[k]


def stem_offset(blade: np.ndarray, sk, node_tree) -> float:
    """Median distance (m) of a blade's voxels from the tube skeleton's surface (distance
    to the nearest node less its radius); inf with no skeleton."""
    if node_tree is None:
        return float("inf")
    d, j = node_tree.query(blade)
    return float(np.median(d - sk.node_radius[j]))


def on_stem_surface(blade: np.ndarray, sk, node_tree) -> bool:
    """A flat-looking patch that lies on a thick stem's surface (within its radius plus a
    margin of the centre line) is stem, not leaf."""
    return stem_offset(blade, sk, node_tree) < STEM_SURFACE


def pick_contact(blade: np.ndarray, touching: np.ndarray) -> np.ndarray:
    """Where the petiole meets the blade: the touching tube voxel farthest out along the
    blade's principal axis (a petiole joins at an end; a stem passing by along a side)."""
    c = blade.mean(0)
    ax = np.linalg.svd(blade - c, full_matrices=False)[2][0]
    t = (touching - c) @ ax
    half = max(float(np.ptp((blade - c) @ ax)) / 2, 1e-6)
    return touching[int(np.argmax(np.abs(t) / half))]


def subtree_sizes(sk) -> list[int]:
    size = [len(ch.nodes) for ch in sk.chains]
    order = sorted(range(len(sk.chains)), key=lambda i: -len(ancestors(sk, i)))
    for i in order:
        p = sk.chains[i].parent
        if p is not None:
            size[p] += size[i]
    return size


def ancestors(sk, i) -> list[int]:
    out = []
    while sk.chains[i].parent is not None:
        i = sk.chains[i].parent
        out.append(i)
    return out
