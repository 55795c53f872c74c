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
