"""Scoring a digital twin against the simulated plant's truth (Table II of the paper).

``sample_cloud`` draws a scan-like point cloud from the plant's true surfaces (what a scanner
or a splat model would see: the pot's outside and rim, the soil, stems, petioles, blades),
with per-point truth ids; ``evaluate`` matches twin components to true leaves (IoU ≥ 0.5 over
the points, not merged with another leaf) and reports segmented / detected counts and the
length, width, area and height errors of the matched leaves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.plants import pot as potlib
from sim.plants.model import ComponentKind, Plant

DENSITY = 1.0e6  # points per m² (1 per mm²): a dense splat model / scan
NOISE = 0.001  # m, isotropic Gaussian noise per axis... see sample_cloud


@dataclass
class SampledCloud:
    points: np.ndarray  # (n, 3) m in W
    colors: np.ndarray  # (n, 3) in [0, 1] (sRGB-ish linear colours of the materials)
    truth: np.ndarray  # (n,) component id of the true surface each point was drawn from


def _visible_faces(plant: Plant, comp) -> np.ndarray:
    """Faces a camera around the plant can see: the pot's bottom and the walls under the soil
    are hidden."""
    t = comp.mesh.triangles()
    keep = np.ones(len(t), bool)
    if comp.kind == ComponentKind.POT:
        c = t.mean(1)
        r = np.hypot(c[:, 0], c[:, 1])
        z_soil = potlib.soil_height(plant.pot)
        inner = r < potlib.outer_radius(plant.pot, c[:, 2]) - 0.5 * potlib.WALL
        keep &= ~(c[:, 2] < 1e-4)  # the bottom
        keep &= ~(inner & (c[:, 2] < z_soil + 5e-4))  # inner wall and floor under the soil
    return keep


def sample_cloud(plant: Plant, density: float = DENSITY, noise: float = NOISE,
                 seed: int = 0) -> SampledCloud:
    """Points drawn uniformly over the visible true surfaces at ``density`` per m², each
    displaced by isotropic Gaussian noise of standard deviation ``noise`` / √3 per axis (so
    the 3D displacement is ``noise`` RMS), coloured by its material with 4 % noise."""
    rng = np.random.default_rng(seed)
    pts, cols, ids = [], [], []
    for comp in plant.components:
        t = comp.mesh.triangles()[_visible_faces(plant, comp)]
        a = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        n = int(rng.poisson(a.sum() * density))
        if n == 0 or a.sum() <= 0:
            continue
        f = rng.choice(len(t), size=n, p=a / a.sum())
        u, v = rng.random(n), rng.random(n)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        p = t[f, 0] + u[:, None] * (t[f, 1] - t[f, 0]) + v[:, None] * (t[f, 2] - t[f, 0])
        base = np.array(comp.material.color, dtype=np.float64)
        c = np.tile(base, (n, 1))
        m = comp.material
        if m.kind == "leaf" and m.variegation_color is not None and m.variegation > 0:
            var = rng.random(n) < m.variegation
            c[var] = m.variegation_color
        c *= rng.uniform(0.96, 1.04, size=(n, 1))
        pts.append(p)
        cols.append(np.clip(c, 0, 1))
        ids.append(np.full(n, comp.id))
    p = np.concatenate(pts)
    p = p + rng.normal(0.0, noise / np.sqrt(3.0), size=p.shape)
    return SampledCloud(p, np.concatenate(cols), np.concatenate(ids))


IOU_MIN = 0.5


def match_leaves(plant: Plant, truth: np.ndarray, labels: np.ndarray,
                 segment_ids: list[int]) -> dict[int, tuple[int, float]]:
    """True leaf id → (segment id, IoU) for each true leaf matched by one segment with
    IoU ≥ 0.5 whose points are not mostly another true leaf's (a merge fails both)."""
    leaf_ids = [lf.leaf_id for lf in plant.leaves]
    out = {}
    seg_set = set(segment_ids)
    for lid in leaf_ids:
        m = truth == lid
        if not m.any():
            continue
        cand, cnt = np.unique(labels[m], return_counts=True)
        best, best_iou = None, 0.0
        for s, inter in zip(cand, cnt, strict=True):
            if s < 0 or int(s) not in seg_set:
                continue
            iou = inter / (m.sum() + (labels == s).sum() - inter)
            if iou > best_iou:
                best, best_iou = int(s), float(iou)
        if best is None or best_iou < IOU_MIN:
            continue
        # merged: another true leaf has ≥ 50 % of its points in this segment too
        inside = truth[labels == best]
        others = [o for o in leaf_ids if o != lid and (inside == o).sum() >= 0.5 * max(
            (truth == o).sum(), 1)]
        if others:
            continue
        out[lid] = (best, best_iou)
    return out


def truth_for_points(plant: Plant, points: np.ndarray, max_dist: float = 0.003) -> np.ndarray:
    """True component id for arbitrary points (e.g. Gaussian centres of a reconstruction):
    the id of the nearest dense noise-free surface sample, −1 farther than ``max_dist``."""
    from scipy.spatial import cKDTree

    ref = sample_cloud(plant, density=4e6, noise=0.0, seed=12345)
    d, j = cKDTree(ref.points).query(points)
    return np.where(d <= max_dist, ref.truth[j], -1)


def evaluate(plant: Plant, truth: np.ndarray, twin) -> dict:
    """Table II figures for one plant: segmented and detected leaves, false detections, and
    MAE / MRE of length, width, area and height over the detected leaves (cm, cm², %)."""
    seg_ids = [int(s) for s in np.unique(twin.segments) if s >= 0] \
        if twin.segments is not None else []
    seg = match_leaves(plant, truth, twin.segments, seg_ids) if seg_ids else {}
    leaf_ids = [c.id for c in twin.leaves()]
    det = match_leaves(plant, truth, twin.labels, leaf_ids)
    matched = {v[0] for v in det.values()}
    rows = []
    for lf in plant.leaves:
        if lf.leaf_id not in det:
            continue
        c = twin.component(det[lf.leaf_id][0])
        s = c.shape
        rows.append(dict(leaf_id=lf.leaf_id, iou=round(det[lf.leaf_id][1], 3),
                         length=(s.length, lf.length), width=(s.width, lf.width),
                         area=(s.area, lf.area), height=(s.height, lf.height)))
    out = {"true_leaves": len(plant.leaves), "segmented": len(seg), "detected": len(det),
           "false_detections": len([i for i in leaf_ids if i not in matched])}
    for key, scale in (("length", 100.0), ("width", 100.0), ("area", 1e4), ("height", 100.0)):
        if rows:
            est = np.array([r[key][0] for r in rows], dtype=float)
            tru = np.array([r[key][1] for r in rows], dtype=float)
            ok = np.isfinite(est)
            err = np.abs(est[ok] - tru[ok])
            out[f"{key}_mae"] = float(err.mean() * scale) if ok.any() else None
            out[f"{key}_mre_pct"] = float((err / tru[ok]).mean() * 100) if ok.any() else None
        else:
            out[f"{key}_mae"] = out[f"{key}_mre_pct"] = None
    out["leaves"] = [dict(leaf_id=r["leaf_id"], iou=r["iou"],
                          **{k: [round(r[k][0], 5), round(r[k][1], 5)]
                             for k in ("length", "width", "area", "height")}) for r in rows]
    return out
