"""Leaf measurements: the paper's box-and-ellipse baseline and surface-based ones.

Ours, and why: a leaf is a bent, cupped sheet, so a bounding box under-reads its length and
width.  We denoise the points onto their local planes, triangulate them in the leaf's own
PCA plane (a leaf is a height field over it), and measure on that surface: length as the
smoothed shortest path from the blade base to the farthest point (the midrib), width as the
longest paths from the midrib out to either edge, area as the sum of the triangle areas.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import ConvexHull, Delaunay, QhullError, cKDTree

from reconstruction.twin.model import SurfaceMesh

MIN_POINTS = 8
SMOOTH_K = 32
EDGE_FACTOR = 3.0  # triangles with an edge longer than this × the median edge are cut away
MIN_EDGE_CUT = 0.005  # m: ... but never one shorter than this (the gaps of a reconstructed
# surface and of a sparse patch; a blade's own notches and sinuses are wider)
MIN_COS = 0.2  # a surface tilted beyond ~78° to the leaf plane is counted at that tilt
PATH_WINDOW = 7  # points in the moving average that smooths graph paths
MIN_DIAMETER_SHARE = 0.7  # base→tip shorter than this × the blade's geodesic diameter: the
# base is not at the blade's end (cordate blades, base at the sinus: ≈ 0.8–0.95)
# a petiole end this far behind the blade's base, in line with its midrib, ends where the
# blade starts: its narrow base was read as tube (reconstructed surfaces); the gap is length
BASE_GAP_MIN = 0.005  # m: two voxels; closer gaps are the voxel grid's (sampled: ≤ 3 mm)
BASE_GAP_MAX = 0.03  # m: farther, the petiole end is not this blade's
BASE_GAP_COS = 0.7  # the gap continues the midrib's first ~1 cm this well
MIDRIB_START = 8  # path points (~1 cm) that give the midrib's direction at the base
BASE_INTERIOR = 0.0025  # m: a base hint's nearest surface point this far inside the outline


@dataclass
class LeafMeasure:
    centre: np.ndarray
    direction: np.ndarray  # base → tip, unit
    normal: np.ndarray  # unit, z ≥ 0
    base: np.ndarray
    tip: np.ndarray
    length: float
    width: float
    area: float
    mesh: SurfaceMesh
    length_obb: float
    width_obb: float
    area_ellipse: float


def paper_box(points: np.ndarray) -> tuple[float, float, float]:
    """The paper's baseline: (length, width) = the two largest extents of the oriented
    bounding box; area = an ellipse fitted (cv2.fitEllipse) to the convex hull of the points
    projected along the box's smallest axis."""
    if len(points) < 5:
        return float("nan"), float("nan"), float("nan")
    try:
        T, ext = trimesh.bounds.oriented_bounds(points)
    except (QhullError, ValueError, np.linalg.LinAlgError):
        return float("nan"), float("nan"), float("nan")
    order = np.argsort(ext)[::-1]
    local = (points @ T[:3, :3].T + T[:3, 3])[:, order[:2]]
    try:
        hull = local[ConvexHull(local).vertices].astype(np.float32)
    except QhullError:
        return float(ext[order[0]]), float(ext[order[1]]), float("nan")
    area = float("nan")
    if len(hull) >= 5:
        (_, _), (a, b), _ = cv2.fitEllipse(hull)
        area = float(np.pi * a * b / 4.0)
    return float(ext[order[0]]), float(ext[order[1]]), area


def _smooth(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each point projected onto the plane of its SMOOTH_K nearest neighbours, and that
    plane's unit normal."""
    k = min(SMOOTH_K, len(points))
    _, idx = cKDTree(points).query(points, k)
    nb = points[idx]
    mu = nb.mean(1)
    d = nb - mu[:, None]
    cov = np.einsum("nki,nkj->nij", d, d) / k
    _, v = np.linalg.eigh(cov)
    nrm = v[:, :, 0]
    return points - ((points - mu) * nrm).sum(1, keepdims=True) * nrm, nrm


def _surface_area(uv: np.ndarray, tri: np.ndarray, local_n: np.ndarray,
                  plane_n: np.ndarray) -> float:
    """Area of the leaf as a height field over its PCA plane: each triangle's area in the
    plane divided by the cosine of the fitted surface's tilt there.  Why not the 3D triangle
    areas: those add the residual noise's roughness (a few mm of noise inflates them by
    10–20 %), while the fitted normals average it out."""
    if len(tri) == 0:
        return 0.0
    t = uv[tri]
    a2 = 0.5 * np.abs((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                      - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1]))
    n = local_n[tri]
    n = n * np.sign(n @ plane_n)[..., None]  # one side
    nm = n.sum(1)
    nm /= np.maximum(np.linalg.norm(nm, axis=1, keepdims=True), 1e-12)
    cos = np.clip(np.abs(nm @ plane_n), MIN_COS, 1.0)
    return float((a2 / cos).sum())


def _path(pred: np.ndarray, end: int) -> list[int]:
    out = [end]
    while pred[out[-1]] >= 0:
        out.append(int(pred[out[-1]]))
    return out[::-1]


def _smooth_length(p: np.ndarray) -> float:
    if len(p) < 2:
        return 0.0
    w = min(PATH_WINDOW, len(p))
    if w >= 3:
        pad = np.concatenate([np.repeat(p[:1], w // 2, 0), p, np.repeat(p[-1:], w // 2, 0)])
        ker = np.ones(w) / w
        q = np.stack([np.convolve(pad[:, k], ker, mode="valid") for k in range(3)], 1)
        q[0], q[-1] = p[0], p[-1]
    else:
        q = p
    return float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum())


def _base_gap(hint: np.ndarray, mid: np.ndarray) -> float:
    """The distance from the petiole end ``hint`` to the midrib's first point ``mid[0]`` if
    the petiole end lies behind the base, in line with the midrib (BASE_GAP_*); else 0."""
    gap = float(np.linalg.norm(mid[0] - hint))
    if not BASE_GAP_MIN < gap <= BASE_GAP_MAX:
        return 0.0
    ax = mid[min(len(mid) - 1, MIDRIB_START)] - mid[0]
    cos = float((mid[0] - hint) @ ax) / max(gap * float(np.linalg.norm(ax)), 1e-12)
    return gap if cos > BASE_GAP_COS else 0.0


def _inside(sm: np.ndarray, outline: np.ndarray, i: int) -> float:
    """Distance (m) from surface point ``i`` to the nearest of the ``outline`` points (the
    vertices of edges used by one triangle only); 0 without an outline."""
    if not len(outline):
        return 0.0
    return float(np.linalg.norm(sm[outline] - sm[i], axis=1).min())


def measure_leaf(points: np.ndarray, base_hint: np.ndarray | None) -> LeafMeasure:
    """Measure one leaf from its points (m, in W); ``base_hint`` is where it joins its
    petiole or stem, if known (else the principal-axis end nearer the z axis)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < MIN_POINTS:
        raise ValueError(f"a leaf needs at least {MIN_POINTS} points, got {len(pts)}")
    centre = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
    e1, e2, nrm = vt[0], vt[1], vt[2]
    if nrm[2] < 0:
        nrm = -nrm
    lo_b, wi_b, ar_b = paper_box(pts)
    sm, local_n = _smooth(pts)
    uv = np.stack([(sm - centre) @ e1, (sm - centre) @ e2], 1)
    try:
        tri = Delaunay(uv).simplices
    except QhullError as e:
        raise ValueError(f"leaf points are degenerate: {e}") from None
    t = sm[tri]
    edges = np.stack([np.linalg.norm(t[:, 1] - t[:, 0], axis=1),
                      np.linalg.norm(t[:, 2] - t[:, 1], axis=1),
                      np.linalg.norm(t[:, 0] - t[:, 2], axis=1)], 1)
    spacing = float(np.median(edges))  # typical edge of the point spacing
    tri = tri[edges.max(1) <= max(EDGE_FACTOR * spacing, MIN_EDGE_CUT)]
    mesh = SurfaceMesh(sm, tri)
    area = _surface_area(uv, tri, local_n, nrm)
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    e, uses = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
    w = np.linalg.norm(sm[e[:, 0]] - sm[e[:, 1]], axis=1) + 1e-12
    n = len(sm)
    g = coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    # work on the largest connected piece of the surface (specks and islands left out)
    _, piece = connected_components(g, directed=False)
    main = piece == np.bincount(piece).argmax()
    if base_hint is None:
        u = np.where(main, uv[:, 0], np.nan)
        ends = [int(np.nanargmin(u)), int(np.nanargmax(u))]
        b = min(ends, key=lambda i: np.hypot(*sm[i, :2]))
    else:
        b = int(np.argmin(np.where(main, np.linalg.norm(sm - base_hint, axis=1), np.inf)))
    d, pred = dijkstra(g, directed=False, indices=b, return_predecessors=True)
    reach = np.isfinite(d)
    tip = int(np.argmax(np.where(reach, d, -1)))
    # a base in the blade's middle (a tube fragment or a passing stem touching the blade
    # there, common on reconstructed surfaces) reaches the tip in far less than the blade's
    # geodesic diameter: then the base is the diameter's other end (the far end from the tip)
    d_tip = dijkstra(g, directed=False, indices=tip)
    far = int(np.argmax(np.where(np.isfinite(d_tip), d_tip, -1)))
    if d[tip] < MIN_DIAMETER_SHARE * d_tip[far] or (
            base_hint is not None and _inside(sm, np.unique(e[uses == 1]), b) > BASE_INTERIOR):
        b = far
        d, pred = dijkstra(g, directed=False, indices=b, return_predecessors=True)
        reach = np.isfinite(d)
        tip = int(np.argmax(np.where(reach, d, -1)))
    mid = _path(pred, tip)
    length = _smooth_length(sm[mid])
    if base_hint is not None:
        length += _base_gap(np.asarray(base_hint, dtype=np.float64), sm[mid])
    dv, pv, src = dijkstra(g, directed=False, indices=mid, min_only=True,
                           return_predecessors=True)
    # side of the midrib: sign of the 2D cross product with the local midrib direction
    pos = {v: k for k, v in enumerate(mid)}
    width = 0.0
    ok = np.isfinite(dv) & (src >= 0)
    if ok.any():
        k = np.array([pos.get(int(s), 0) for s in src[ok]])
        a_i = np.array(mid)[np.maximum(k - 2, 0)]
        b_i = np.array(mid)[np.minimum(k + 2, len(mid) - 1)]
        tan = uv[b_i] - uv[a_i]
        rel = uv[ok] - uv[src[ok]]
        cross = tan[:, 0] * rel[:, 1] - tan[:, 1] * rel[:, 0]
        side = np.sign(cross)
        # the part of the way out that is across the midrib (lobes behind the base reach
        # the midrib's end obliquely)
        sin = np.abs(cross) / np.maximum(np.linalg.norm(tan, axis=1)
                                         * np.linalg.norm(rel, axis=1), 1e-12)
        lateral = dv[ok] * sin
        idx = np.nonzero(ok)[0]
        for sgn in (1.0, -1.0):
            sel = side == sgn
            if sel.any():
                j = int(np.argmax(np.where(sel, lateral, -1.0)))
                width += _smooth_length(sm[_path(pv, int(idx[j]))]) * float(sin[j])
    direction = sm[tip] - sm[b]
    nd = np.linalg.norm(direction)
    direction = direction / nd if nd > 0 else e1
    return LeafMeasure(centre, direction, nrm, sm[b].copy(), sm[tip].copy(), length, width,
                       area, mesh, lo_b, wi_b, ar_b)
