"""Centre lines of stems and petioles from their voxels, by level sets of the geodesic
distance from each tube's lowest voxel (a Reeb-graph skeleton): why — it needs no cylinder
model per branch, follows bends, and its branch points are where the level sets split.

Each node is one connected piece of one level set: its centroid is a centre-line point and
the median distance of its voxels from the centroid the local radius.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

STEP = 0.005  # m between level sets
MIN_TUBE_VOXELS = 4
MIN_RADIUS = 0.001  # m


@dataclass
class Chain:
    """An unbranched run of skeleton nodes, base to tip."""

    nodes: list[int]
    parent: int | None = None  # index of the chain it grows from
    children: list[int] = field(default_factory=list)


@dataclass
class Skeleton:
    node_xyz: np.ndarray  # (K, 3)
    node_radius: np.ndarray  # (K,)
    node_parent: np.ndarray  # (K,) −1 for roots
    voxel_node: np.ndarray  # (V,) node of each tube voxel, −1 otherwise
    chains: list[Chain]
    voxel_dist: np.ndarray  # (V,) geodesic distance from the voxel's root (inf off-tube)


def build(centres: np.ndarray, pairs: np.ndarray, tube: np.ndarray) -> Skeleton:
    n = len(centres)
    e = pairs[tube[pairs[:, 0]] & tube[pairs[:, 1]]]
    w = np.linalg.norm(centres[e[:, 0]] - centres[e[:, 1]], axis=1) + 1e-9
    g = coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    ncomp, comp = connected_components(g, directed=False)
    voxel_node = np.full(n, -1)
    dist = np.full(n, np.inf)
    xyz, rad, par = [], [], []
    for c in range(ncomp):
        members = np.nonzero((comp == c) & tube)[0]
        if len(members) < MIN_TUBE_VOXELS:
            continue
        root = members[np.argmin(centres[members, 2])]
        d = dijkstra(g, directed=False, indices=root)
        dist[members] = d[members]
        level = np.floor(d[members] / STEP).astype(np.int64)
        lv = np.full(n, -1)
        lv[members] = level
        same = e[(lv[e[:, 0]] >= 0) & (lv[e[:, 0]] == lv[e[:, 1]])]
        sg = coo_matrix((np.ones(len(same)), (same[:, 0], same[:, 1])), shape=(n, n))
        _, piece = connected_components(sg, directed=False)
        keys = piece[members]
        uniq, inv = np.unique(keys, return_inverse=True)
        base = len(xyz)
        for k in range(len(uniq)):
            vox = members[inv == k]
            cen = centres[vox].mean(0)
            xyz.append(cen)
            rad.append(max(float(np.median(np.linalg.norm(centres[vox] - cen, axis=1))),
                           MIN_RADIUS))
            par.append(-1)
            voxel_node[vox] = base + k
        # parents: the node one level down that shares the most edges
        cross = e[(voxel_node[e[:, 0]] >= base) & (voxel_node[e[:, 1]] >= base)]
        a, b = voxel_node[cross[:, 0]], voxel_node[cross[:, 1]]
        la, lb = lv[cross[:, 0]], lv[cross[:, 1]]
        up = np.concatenate([np.stack([a, b], 1)[la == lb + 1], np.stack([b, a], 1)[lb == la + 1]])
        if len(up):
            pairs_u, cnt = np.unique(up, axis=0, return_counts=True)
            order = np.lexsort((-cnt, pairs_u[:, 0]))
            pairs_u = pairs_u[order]
            first = np.unique(pairs_u[:, 0], return_index=True)[1]
            for child, parent in pairs_u[first]:
                par[child] = int(parent)
    node_xyz = np.array(xyz).reshape(-1, 3)
    node_parent = np.array(par, dtype=np.int64)
    return Skeleton(node_xyz, np.array(rad), node_parent, voxel_node, _chains(node_parent), dist)


def _chains(parent: np.ndarray) -> list[Chain]:
    """Split the node forest into unbranched chains (a new chain at every fork)."""
    k = len(parent)
    kids = [[] for _ in range(k)]
    for i, p in enumerate(parent):
        if p >= 0:
            kids[p].append(i)
    chains: list[Chain] = []
    stack = [(int(r), None) for r in np.nonzero(parent < 0)[0]]
    while stack:
        start, pchain = stack.pop()
        nodes = [start]
        while len(kids[nodes[-1]]) == 1:
            nodes.append(kids[nodes[-1]][0])
        ci = len(chains)
        chains.append(Chain(nodes, pchain))
        if pchain is not None:
            chains[pchain].children.append(ci)
        for kid in kids[nodes[-1]]:
            stack.append((kid, ci))
    return chains


def surface_radii(sk: Skeleton, points: np.ndarray, point_voxel: np.ndarray) -> np.ndarray:
    """Each node's tube radius from the points on the tube's surface: the median distance of
    the node's points from the local centre line (through the node, along the line joining its
    neighbours), then the median over the node and its chain neighbours.

    Why not ``node_radius``: that is the spread of voxel centroids about the node, which counts
    the level set's length along the tube (STEP) and the voxel size, and so reads a 1.2 mm
    petiole as about 3 mm.  The plan's collision obstacles are these tubes, so an inflated
    radius blocks tool poses that are free.  The window median drops the spike at a fork,
    whose level-set piece holds the start of every branch."""
    k = len(sk.node_xyz)
    out = np.array(sk.node_radius, float, copy=True)
    if k == 0:
        return out
    pts = np.asarray(points, float)
    pv = np.asarray(point_voxel)
    pt_node = np.where(pv >= 0, sk.voxel_node[np.clip(pv, 0, None)], -1)
    order = np.argsort(pt_node, kind="stable")
    bounds = np.searchsorted(pt_node[order], np.arange(k + 1))
    kids = [[] for _ in range(k)]
    for i, p in enumerate(sk.node_parent):
        if p >= 0:
            kids[p].append(i)
    raw = np.full(k, np.nan)
    for i in range(k):
        P = pts[order[bounds[i]:bounds[i + 1]]]
        if len(P) < 3:
            continue
        prev = sk.node_xyz[sk.node_parent[i]] if sk.node_parent[i] >= 0 else sk.node_xyz[i]
        nxt = sk.node_xyz[kids[i][0]] if kids[i] else sk.node_xyz[i]
        t = nxt - prev
        if np.linalg.norm(t) < 1e-9:  # a lone node: the points' own main axis
            t = np.linalg.svd(P - P.mean(0), full_matrices=False)[2][0]
        t = t / np.linalg.norm(t)
        off = P - sk.node_xyz[i]
        perp = off - np.outer(off @ t, t)
        raw[i] = float(np.median(np.linalg.norm(perp, axis=1)))
    for i in range(k):
        window = [i] + kids[i] + ([int(sk.node_parent[i])] if sk.node_parent[i] >= 0 else [])
        vals = raw[window]
        vals = vals[np.isfinite(vals)]
        if len(vals):
            out[i] = max(float(np.median(vals)), MIN_RADIUS)
    return out
