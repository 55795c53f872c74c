"""A slow, obviously-correct 3DGS renderer: numpy, one pixel and one Gaussian at a time,
written from the textbook formulas without sharing code with the rasterizer. The tests
compare the rasterizer against it; the benchmark times it (on a subset of pixels)."""

from __future__ import annotations

import numpy as np


def _rot(q):
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def render_reference(means, quats, scales, opacities, colors, viewmat, K, width, height,
                     background=None, eps2d=0.3, near=0.01, pixels=None,
                     antialiased=False):
    """→ (image [H, W, D], alpha [H, W], accumulated depth [H, W]); pixel centres at integers.

    ``pixels``: optional list of (x, y) to render (others stay 0), for timing on a subset.
    """
    means, colors = np.asarray(means, float), np.asarray(colors, float)
    R, t = np.asarray(viewmat, float)[:3, :3], np.asarray(viewmat, float)[:3, 3]
    fx, fy, cx, cy = K[0][0], K[1][1], K[0][2], K[1][2]
    splats = []
    for i in range(len(means)):
        x, y, z = R @ means[i] + t
        if z <= near or opacities[i] <= 1 / 255:
            continue
        S = np.diag(scales[i])
        cov_cam = R @ _rot(quats[i]) @ S @ S @ _rot(quats[i]).T @ R.T
        # clamp of the Jacobian's evaluation point to 1.3× the field of view, as gsplat does
        lx = 0.3 * 0.5 * width / fx
        ly = 0.3 * 0.5 * height / fy
        u = min(max(x / z, -cx / fx - lx), (width - cx) / fx + lx)
        v = min(max(y / z, -cy / fy - ly), (height - cy) / fy + ly)
        J = np.array([[fx / z, 0, -fx * u / z], [0, fy / z, -fy * v / z]])
        cov2 = J @ cov_cam @ J.T + eps2d * np.eye(2)
        o = opacities[i]
        if antialiased:  # keep the integrated opacity of the blurred splat
            o = o * np.sqrt(np.linalg.det(cov2 - eps2d * np.eye(2)) / np.linalg.det(cov2))
        splats.append((z, np.array([fx * x / z + cx, fy * y / z + cy]), np.linalg.inv(cov2),
                       o, colors[i]))
    splats.sort(key=lambda s: s[0])
    D = colors.shape[1]
    img = np.zeros((height, width, D))
    acc, dep = np.zeros((height, width)), np.zeros((height, width))
    todo = pixels if pixels is not None else [(x, y) for y in range(height)
                                              for x in range(width)]
    for px, py in todo:
        T = 1.0
        for z, m, conic, o, c in splats:
            d = np.array([px, py]) - m
            a = min(0.99, o * np.exp(-0.5 * d @ conic @ d))
            if a < 1 / 255:
                continue
            img[py, px] += T * a * c
            acc[py, px] += T * a
            dep[py, px] += T * a * z
            T *= 1 - a
        if background is not None:
            img[py, px] += T * np.asarray(background, float)
    return img, acc, dep
