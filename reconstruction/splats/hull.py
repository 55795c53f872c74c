"""The masks' visual hull: where the plant can be, seen from every camera.

A point is inside when every view it projects into sees plant there (mask coverage > 0 after a
small dilation, for pose and mask error) and at least one view sees it. The hull seeds the
splats and defines floaters (mass outside it).
"""

from __future__ import annotations

import cv2
import numpy as np


def _dilated(view, px: int) -> np.ndarray:
    """Where a view allows plant: the mask (dilated) or an ArUco marker (unknown)."""
    m = ((view.coverage.numpy() > 0) | view.unknown.numpy()).astype(np.uint8)
    if px > 0:
        m = cv2.dilate(m, np.ones((2 * px + 1, 2 * px + 1), np.uint8))
    return m.astype(bool)


def carve(points: np.ndarray, views, dilate_px: int = 1, masks=None, tolerance: int = 0
          ) -> np.ndarray:
    """Bool [P]: inside the visual hull of ``views``.

    ``tolerance``: how many views may see background at a point that still counts as inside.
    Occluders that are not in the mask (the turntable hides the pot's foot from the low
    cameras) carve real plant away in a few views; a small tolerance keeps it. Points are
    dropped as soon as they exceed it, so the cost falls with every view.
    """
    pts = np.asarray(points, np.float64)
    alive = np.arange(len(pts))
    misses = np.zeros(len(pts), np.int32)
    seen = np.zeros(len(pts), bool)
    for i, v in enumerate(views):
        if len(alive) == 0:
            break
        m = masks[i] if masks is not None else _dilated(v, dilate_px)
        V, K = v.viewmat.double().numpy(), v.K.double().numpy()
        pc = pts[alive] @ V[:3, :3].T + V[:3, 3]
        z = pc[:, 2]
        front = z > 1e-6
        zs = np.where(front, z, 1.0)
        u = np.where(front, np.rint(K[0, 0] * pc[:, 0] / zs + K[0, 2]), -1).astype(np.int64)
        w = np.where(front, np.rint(K[1, 1] * pc[:, 1] / zs + K[1, 2]), -1).astype(np.int64)
        on = front & (u >= 0) & (u < v.width) & (w >= 0) & (w < v.height)
        hit = np.zeros(len(alive), bool)
        hit[on] = m[w[on], u[on]]
        seen[alive[on]] = True
        misses[alive[on & ~hit]] += 1
        alive = alive[misses[alive] <= tolerance]
    inside = np.zeros(len(pts), bool)
    inside[alive] = True
    return inside & seen


def _grid(lo, hi, step):
    axes = [np.arange(lo[k] + step / 2, hi[k], step) for k in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return g


def visual_hull(views, voxel: float = 0.002, coarse: float = 0.008, dilate_px: int = 1
                ) -> np.ndarray:
    """Centres [V, 3] of ``voxel``-sized cells inside the hull (coarse-to-fine carving).

    The search box comes from the cameras: they circle the plant's z axis (plant frame), so
    the plant lies within the smallest camera radius of that axis and their height range.
    """
    masks = [_dilated(v, dilate_px) for v in views]
    c = np.array([v.centre for v in views])
    r = 0.95 * float(np.hypot(c[:, 0], c[:, 1]).min())
    lo = np.array([-r, -r, min(c[:, 2].min() - r, -0.05)])
    hi = np.array([r, r, c[:, 2].max() + r])
    pts = _grid(lo, hi, coarse)
    # coarse cells are kept when any sample in them survives: test the corners too
    step = coarse
    keep = carve(pts, views, masks=[cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8))
                                    .astype(bool) for m in masks])
    pts = pts[keep]
    while step > voxel * 1.01:
        step /= 2
        offs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]) * step / 2
        pts = (pts[:, None, :] + offs[None]).reshape(-1, 3)
        pts = pts[carve(pts, views, masks=masks if step <= voxel * 1.01 else
                        [cv2.dilate(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
                         for m in masks])]
    if len(pts) == 0:
        raise ValueError("the masks' visual hull is empty: masks and camera poses disagree "
                         "(check the calibration and that the masks show the plant)")
    return pts


def point_colours(points: np.ndarray, views) -> np.ndarray:
    """Mean colour [P, 3] of each point over the views that see it inside the mask."""
    acc = np.zeros((len(points), 3))
    n = np.zeros(len(points))
    for v in views:
        V, K = v.viewmat.double().numpy(), v.K.double().numpy()
        pc = points @ V[:3, :3].T + V[:3, 3]
        z = np.maximum(pc[:, 2], 1e-6)
        u = np.rint(K[0, 0] * pc[:, 0] / z + K[0, 2]).astype(np.int64)
        w = np.rint(K[1, 1] * pc[:, 1] / z + K[1, 2]).astype(np.int64)
        on = (pc[:, 2] > 1e-6) & (u >= 0) & (u < v.width) & (w >= 0) & (w < v.height)
        on[on] &= v.inside.numpy()[w[on], u[on]]
        acc[on] += v.image.numpy()[w[on], u[on]]
        n[on] += 1
    out = np.full((len(points), 3), 0.5)
    seen = n > 0
    out[seen] = acc[seen] / n[seen, None]
    return out
