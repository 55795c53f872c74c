"""From a loaded cloud to the twin: frame, pot and soil, blades and tubes, stems, leaves,
measurements, order and labels.  One function, :func:`build_twin`; each step lives in its own
module and this one only wires them and keeps the point bookkeeping.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from reconstruction.twin import (
    attach,
    detect,
    normsplit,
    rejoin,
    segment,
    skeleton,
    splatsurface,
    tipblade,
)
from reconstruction.twin.frame import fit_frame
from reconstruction.twin.loading import Cloud
from reconstruction.twin.measure import measure_leaf
from reconstruction.twin.model import Component, LeafShape, Polyline, Twin
from reconstruction.twin.potsoil import RIM_OUT, pot_soil_masks

MIN_INPUT_POINTS = 50
NOISY = 0.0012  # m of surface spread beyond which the note warns (≈ 2 mm RMS point noise)
SHADOW_RADIUS = 0.015  # m: a leaf with another leaf's points this close above its centre
MIN_STEM_VOXELS = 4
MIN_TUBE_TREE_VOXELS = 10  # a connected tube structure smaller than this is noise
MIN_CHAIN_NODES = 3  # shorter side chains (< 1.5 cm) are folded into their parent
# m over the pot's bottom: points this low outside the pot lie on the table (a reconstruction
# holds the turntable's markers, smeared ±1 cm); a leaf drooping to the table is lost too
TABLE_BAND = 0.02


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.array([0.0, 0.0, 1.0])


def _pca_dir(p: np.ndarray) -> np.ndarray:
    if len(p) < 2:
        return np.array([0.0, 0.0, 1.0])
    d = np.linalg.svd(p - p.mean(0), full_matrices=False)[2][0]
    return d if d[2] >= 0 else -d


def build_twin(cloud: Cloud, detector: str = "ours", measure: str = "surface") -> Twin:
    """The twin of ``cloud``.  ``detector``: "ours" or "paper"; ``measure``: "surface"
    (ours) or "paper" (box and ellipse)."""
    if detector not in ("ours", "paper"):
        raise ValueError(f"detector must be 'ours' or 'paper', not {detector!r}")
    if measure not in ("surface", "paper"):
        raise ValueError(f"measure must be 'surface' or 'paper', not {measure!r}")
    n_in = cloud.n_input
    if len(cloud.points) == 0:
        raise ValueError("the cloud has no finite points"
                         + (f" ({n_in} rows, none finite)" if n_in else " (it is empty)"))
    if len(cloud.points) < MIN_INPUT_POINTS:
        raise ValueError(f"the cloud has {len(cloud.points)} finite points; at least "
                         f"{MIN_INPUT_POINTS} are needed to find a plant")
    notes: list[str] = []
    frame = fit_frame(cloud.points)
    p_W = cloud.points - frame.origin
    T = np.eye(4)
    T[:3, :3] = cloud.R_input_zup.T
    T[:3, 3] = cloud.R_input_zup.T @ frame.origin
    if frame.source == "stem_base":
        notes.append("no pot found: plant frame at the base of the lowest structure")
    pot_m, soil_m, hidden = pot_soil_masks(p_W, frame)
    lab_local = np.full(len(p_W), -1)  # provisional component keys per kept point
    comps: list[dict] = []

    def add(kind, idx, **kw):
        comps.append(dict(kind=kind, idx=np.asarray(idx), **kw))
        lab_local[idx] = len(comps) - 1
        return len(comps) - 1

    def extend(k, idx):
        comps[k]["idx"] = np.concatenate([comps[k]["idx"], idx])
        lab_local[idx] = k

    if frame.pot is not None and pot_m.any():
        add("pot", np.nonzero(pot_m)[0], cylinder=frame.pot)
    if soil_m.any():
        add("soil", np.nonzero(soil_m)[0])
    plant_idx = np.nonzero(~(pot_m | soil_m | hidden))[0]
    below = p_W[plant_idx, 2] < -0.01  # under the pot's bottom: turntable, floor, floaters
    if frame.pot is not None:  # on the table beside the pot: turntable markers, props
        a, b = frame.wall
        q = p_W[plant_idx]
        below |= (q[:, 2] < TABLE_BAND) & (np.hypot(q[:, 0], q[:, 1]) > a + b * np.clip(
            q[:, 2], 0.0, None) + RIM_OUT)
    plant_idx = plant_idx[~below]
    stems_found, thick = False, 0.0
    if len(plant_idx) >= MIN_INPUT_POINTS:
        stems_found, thick = _plant_parts(p_W, cloud.colors, plant_idx, add, extend, comps,
                                          frame)
        notes.append(f"surface spread ≈ {thick * 1000:.1f} mm (median thinnest local spread)")
        if thick > NOISY:
            notes.append(f"the cloud is noisy (> {NOISY * 1000:.1f} mm): leaf segmentation and "
                         "measures are unreliable")
    else:
        notes.append(f"only {len(plant_idx)} points above the pot: no plant parts")
    twin_comps = _finish(p_W, comps, detector, measure, stems_found, notes, thick)
    labels = np.full(n_in, -1, dtype=np.int64)
    kept = np.nonzero(cloud.keep)[0]
    key_to_id = {k: c.id for k, c in twin_comps}
    lab = np.array([key_to_id.get(int(k), -1) for k in lab_local]) if len(lab_local) else lab_local
    labels[kept] = lab
    segs = np.full(n_in, -1, dtype=np.int64)
    segs[kept] = lab_local
    comps_sorted = [c for _, c in twin_comps]
    for c in comps_sorted:
        c.points = p_W[labels[kept] == c.id]
        c.n_points = len(c.points)
    if not any(c.is_leaf for c in comps_sorted):
        notes.append("no leaves found")
    if cloud.gaussians is not None:  # labels belong to the Gaussians, not the surface points
        labels, segs, n_on = splatsurface.labels_for_gaussians(cloud.gaussians, cloud.points,
                                                                labels, segs)
        notes.append(f"splat model analysed through its rendered surface: {len(p_W)} surface "
                     f"points; {n_on} of {len(labels)} Gaussians within "
                     f"{splatsurface.LABEL_RADIUS * 1000:.0f} mm of it carry its labels")
    return Twin(comps_sorted, labels, T, frame.source, "m", "z", input_kind=cloud.kind,
                detector=detector, notes=notes, segments=segs)


def _plant_parts(p_W, colors, plant_idx, add, extend, comps, frame) -> tuple[bool, float]:
    """Blades and tubes of the plant points; registers provisional components via ``add``.
    Returns whether any stem structure was found, and the surface spread (m): the median
    thinnest standard deviation of the 8 mm balls, about the noise of a thin surface."""
    q = p_W[plant_idx]
    vc = segment.voxel_features(q, None if colors is None else colors[plant_idx])
    reg = segment.blade_regions(vc)
    nv = len(vc.centres)
    tube = reg < 0
    sk = skeleton.build(vc.centres, vc.pairs, tube)
    reg2 = tipblade.tip_blades(vc, sk, reg, q)  # small blades ending a tube chain
    if (reg2 != reg).any():
        reg, tube = reg2, reg2 < 0
        sk = skeleton.build(vc.centres, vc.pairs, tube)
    # geodesic order over the whole plant graph from the lowest tube voxel near the axis
    pr = vc.pairs
    w = np.linalg.norm(vc.centres[pr[:, 0]] - vc.centres[pr[:, 1]], axis=1) + 1e-9
    g = coo_matrix((w, (pr[:, 0], pr[:, 1])), shape=(nv, nv)).tocsr()
    tube_ids = np.nonzero(tube & (sk.voxel_node >= 0))[0]
    stems = len(tube_ids) >= MIN_STEM_VOXELS
    if stems:
        # the root is in the plant's largest connected piece: a speck of tube at the soil,
        # apart from the plant, left every blade of a reconstructed rosette unreachable
        _, piece = connected_components(g, directed=False)
        size = np.bincount(piece)[piece[tube_ids]]
        cand = tube_ids[size == size.max()]
        c = vc.centres[cand]
        root = int(cand[np.argmin(c[:, 2] + 0.5 * np.hypot(c[:, 0], c[:, 1]))])
        order_d = dijkstra(g, directed=False, indices=root)
    else:
        order_d = np.full(nv, np.inf)
    pt_vox = vc.point_voxel
    radii = skeleton.surface_radii(sk, q, pt_vox)  # the tubes' own radii (obstacles)
    # stems: main path by heaviest subtree from the root node, chains otherwise
    node_chain = {}
    for ci, ch in enumerate(sk.chains):
        for nd in ch.nodes:
            node_chain[nd] = ci
    main_chains = set()
    if stems:
        root_node = int(sk.voxel_node[root])
        ci = node_chain.get(root_node)
        size = attach.subtree_sizes(sk)
        while ci is not None:
            main_chains.add(ci)
            kids = sk.chains[ci].children
            if not kids:
                break
            best = max(kids, key=lambda k: size[k])
            tip_dir = _unit(sk.node_xyz[sk.chains[best].nodes[-1]]
                            - sk.node_xyz[sk.chains[best].nodes[0]])
            if tip_dir[2] < 0.5:  # the heaviest branch leans over: the main stem ends
                break
            ci = best
    chain_key = {}
    vox_chain = np.array([node_chain.get(int(nd), -1) if nd >= 0 else -1
                          for nd in sk.voxel_node])
    main_vox = np.isin(vox_chain, list(main_chains)) if main_chains else np.zeros(nv, bool)
    if main_vox.any():
        nodes = [nd for ci in sorted(main_chains, key=lambda c: sk.chains[c].nodes[0])
                 for nd in sk.chains[ci].nodes]
        nodes = sorted(set(nodes), key=lambda nd: float(sk.node_xyz[nd, 2]))
        k = add("main_stem", plant_idx[main_vox[pt_vox]],
                polyline=Polyline(sk.node_xyz[nodes], radii[nodes]),
                order=float(order_d[main_vox].min()) if stems else 0.0, parent=None)
        for ci in main_chains:
            chain_key[ci] = k
    chain_root = [ci for ci in range(len(sk.chains))]
    for ci, ch in enumerate(sk.chains):  # parents come before their children
        if ch.parent is not None:
            chain_root[ci] = chain_root[ch.parent]
    tree_vox = np.zeros(len(sk.chains), np.int64)
    np.add.at(tree_vox, np.array(chain_root, dtype=np.int64)[vox_chain[vox_chain >= 0]], 1)
    for ci, ch in enumerate(sk.chains):
        if ci in main_chains:
            continue
        vox = vox_chain == ci
        if tree_vox[chain_root[ci]] < MIN_TUBE_TREE_VOXELS:
            continue  # a speck of tube on its own: noise, left unlabelled
        if len(ch.nodes) < MIN_CHAIN_NODES and chain_key.get(ch.parent) is not None:
            extend(chain_key[ch.parent], plant_idx[vox[pt_vox]])  # a twig: part of its parent
            chain_key[ci] = chain_key[ch.parent]
            continue
        nodes = ch.nodes
        if ch.parent is not None:  # start the polyline where it leaves its parent
            nodes = [sk.chains[ch.parent].nodes[-1]] + nodes
        k = add("side_stem", plant_idx[vox[pt_vox]],
                polyline=Polyline(sk.node_xyz[nodes], radii[nodes]),
                order=float(order_d[vox].min()), parent_chain=ch.parent)
        chain_key[ci] = k
    for c in comps:
        if "parent_chain" in c:
            c["parent_key"] = chain_key.get(c.pop("parent_chain"))
    # blades
    tree_t = cKDTree(vc.centres[tube]) if tube.any() else None
    tube_idx = np.nonzero(tube)[0]
    tips = [ch.nodes[-1] for ch in sk.chains if not ch.children]
    node_tree = cKDTree(sk.node_xyz) if len(sk.node_xyz) else None
    node_order = np.full(len(sk.node_xyz), np.inf)  # geodesic distance from the root
    on = sk.voxel_node >= 0
    np.minimum.at(node_order, sk.voxel_node[on], order_d[on])
    if stems:  # petiole ends of real tube structures, not of specks beside a blade
        roots = np.array([attach.root_of(sk, t) for t in tips], dtype=np.int64)
        all_roots = np.array([attach.root_of(sk, i) for i in range(len(sk.node_xyz))])
        size = np.bincount(all_roots, minlength=len(sk.node_xyz))
        cut = attach.split_touching(vc, reg, sk, [t for t, r in zip(tips, roots, strict=True)
                                            if size[r] >= attach.MIN_TUBE_NODES])
        joined = rejoin.join_cells(vc, reg, cut)  # cuts through one blade (false petiole ends)
        split = normsplit.split_by_normals(vc, joined)  # touching leaves no petiole end split
        # a blade cut by a false petiole end whose other part normsplit then took from the
        # blade beyond it: join those parts too, never undoing normsplit's own cuts
        reg = rejoin.join_cells(vc, reg, split, apart=joined)
    for r in np.unique(reg[reg >= 0]):
        vox = reg == r
        vi = np.nonzero(vox)[0]
        idx = plant_idx[vox[pt_vox]]
        contact, parent_key, dist = None, None, np.inf
        if tree_t is not None:
            dd, jj = tree_t.query(vc.centres[vi], distance_upper_bound=segment.LINK * 1.5)
            hit = np.isfinite(dd)
            if hit.any():
                contact = attach.petiole_end(vc.centres[vi], sk, tips, node_order)
                if contact is None:
                    contact = attach.pick_contact(vc.centres[vi], vc.centres[tube_idx[jj[hit]]])
                tv = tube_idx[jj[hit]]
                ch = vox_chain[tv]
                ch = ch[ch >= 0]
                if len(ch):
                    parent_key = chain_key.get(int(np.bincount(ch).argmax()))
                dist = 0.0
            else:
                dist = float(tree_t.query(vc.centres[vi])[0].min())
        offset = attach.stem_offset(vc.centres[vi], sk, node_tree)
        on_stem = offset < attach.STEM_SURFACE
        base_order = float(order_d[vi].min()) if np.isfinite(order_d[vi]).any() else np.inf
        add("blade", idx, contact=contact, parent_key=parent_key, stem_distance=dist,
            order=base_order, on_stem=on_stem, stem_offset=offset,
            geo=(vc.centres[vi], order_d[vi]))
    return bool(stems), float(np.median(np.sqrt(vc.evals[:, 2])))


def _finish(p_W, comps, detector, measure, stems_found, notes,
            spread) -> list[tuple[int, Component]]:
    """Classify, measure and order the provisional components; (key, Component) pairs."""
    segs = []
    for k, c in enumerate(comps):
        kind = {"main_stem": "stem", "side_stem": "stem"}.get(c["kind"], c["kind"])
        if kind == "blade" and c.get("on_stem"):
            kind = "stem_patch"
        segs.append(detect.Segment(k, p_W[c["idx"]], kind, attached=c.get("contact") is not None,
                                   stem_distance=c.get("stem_distance", np.inf),
                                   stem_offset=c.get("stem_offset", np.inf)))
    if detector == "paper":
        leaf_keys = detect.paper_rule(segs)
        scores = {k: 1.0 for k in leaf_keys}
    else:
        scores = {s.key: detect.leaf_score(s, stems_found, spread) for s in segs}
        leaf_keys = {k for k, v in scores.items() if v > 0}
    out = []
    leaf_pts = []
    for k, c in enumerate(comps):
        pts = p_W[c["idx"]]
        if len(pts) == 0:
            continue
        kind = c["kind"]
        if k in leaf_keys:
            try:
                m = measure_leaf(pts, c.get("contact"))
                if (c.get("geo") is not None and attach.tip_nearer_root(m, *c["geo"])) or \
                        attach.tip_nearer_axis(m):
                    m = measure_leaf(pts, m.tip)  # the blade hangs the other way
            except ValueError as e:
                notes.append(f"segment {k} left out: {e}")
                continue
            if measure == "paper":
                shape = LeafShape(m.length_obb, m.width_obb, m.area_ellipse, float(m.centre[2]),
                                  "paper", m.length_obb, m.width_obb, m.area_ellipse)
                direction, base = _pca_dir(pts), None
            else:
                shape = LeafShape(m.length, m.width, m.area, float(m.centre[2]), "surface",
                                  m.length_obb, m.width_obb, m.area_ellipse)
                direction, base = m.direction, m.base
            comp = Component(0, "leaf_top", m.centre, direction, pts, len(pts), shape=shape,
                             normal=m.normal, base=base, mesh=m.mesh, score=scores.get(k, 1.0))
            leaf_pts.append(pts)
        elif kind in ("main_stem", "side_stem"):
            pl = _centre_line(c["polyline"], pts)
            d = _unit(pl.points[-1] - pl.points[0]) if len(pl.points) > 1 else _pca_dir(pts)
            comp = Component(0, kind, pts.mean(0), d, pts, len(pts), base=pl.points[0].copy(),
                             polyline=pl)
        elif kind in ("pot", "soil"):
            comp = Component(0, kind, pts.mean(0), np.array([0.0, 0.0, 1.0]), pts, len(pts),
                             cylinder=c.get("cylinder"))
        else:
            continue  # blade regions that are not leaves: left unlabelled
        out.append((k, comp, c))
    _shadow_classes([o[1] for o in out if o[1].is_leaf])
    rank = {"pot": 0, "soil": 1, "main_stem": 2}

    def key(o):
        k, comp, c = o
        r = rank.get(comp.cls, 3)
        return (r, c.get("order", np.inf), float(comp.centre[2]))

    out.sort(key=key)
    k_to_id = {}
    for i, (k, comp, _) in enumerate(out, 1):
        comp.id = i
        k_to_id[k] = i
    for _, comp, c in out:
        pk = c.get("parent_key")
        comp.parent = k_to_id.get(pk) if pk is not None else None
    return [(k, comp) for k, comp, _ in out]


def _centre_line(pl: Polyline, pts: np.ndarray) -> Polyline:
    """A stem's centre line with at least two points: a chain of one skeleton node (a short
    tube on its own) gets the segment through its points' principal axis, between the 2nd
    and 98th percentiles along it, ordered upward, with the node's radius (or the points'
    median distance from the axis)."""
    if len(pl.points) >= 2 or len(pts) < 2:
        return pl
    c = pts.mean(0)
    d = _pca_dir(pts)
    t = (pts - c) @ d
    lo, hi = np.quantile(t, [0.02, 0.98])
    if hi - lo < 1e-6:
        return pl
    off = np.linalg.norm((pts - c) - np.outer(t, d), axis=1)
    r = float(pl.radius[0]) if len(pl.radius) else float(np.median(off))
    return Polyline(np.stack([c + lo * d, c + hi * d]), np.full(2, r))


def _shadow_classes(leaves: list[Component]) -> None:
    """leaf_bottom if another leaf has points within SHADOW_RADIUS (horizontally) of its centre
    and above it; else leaf_top."""
    for lf in leaves:
        lf.cls = "leaf_top"
        for other in leaves:
            if other is lf:
                continue
            d = np.hypot(other.points[:, 0] - lf.centre[0], other.points[:, 1] - lf.centre[1])
            if np.any((d < SHADOW_RADIUS) & (other.points[:, 2] > lf.centre[2] + 0.005)):
                lf.cls = "leaf_bottom"
                break
