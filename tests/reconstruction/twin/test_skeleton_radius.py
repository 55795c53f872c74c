"""Stem radii in the twin: the plan's collision obstacles are these tubes."""

import numpy as np

from reconstruction.twin import segment, skeleton


def _tube(a, b, r, n, rng, noise=0.0003):
    """Points on the surface of a tube from ``a`` to ``b`` of radius ``r``."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    t = (b - a) / np.linalg.norm(b - a)
    u = np.cross(t, [1.0, 0.0, 0.0] if abs(t[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(t, u)
    s = rng.uniform(0, 1, n)
    ang = rng.uniform(0, 2 * np.pi, n)
    p = a + np.outer(s, b - a) + r * (np.outer(np.cos(ang), u) + np.outer(np.sin(ang), v))
    return p + rng.normal(0, noise, p.shape)


def test_tube_radii_are_read_from_the_surface_not_from_the_level_set_spread():
    """A 4 mm stem with a 1.5 mm branch: ``surface_radii`` reads both within 25 % (the old
    per-node spread of voxel centroids reads the thin branch over a third too thick, which
    blocks tool poses that are free)."""
    rng = np.random.default_rng(0)
    stem = _tube([0, 0, 0], [0, 0, 0.15], 0.004, 20000, rng)
    branch = _tube([0, 0, 0.08], [0.08, 0, 0.14], 0.0015, 6000, rng)
    pts = np.concatenate([stem, branch])
    vc = segment.voxel_features(pts, None)
    tube = np.ones(len(vc.centres), bool)
    sk = skeleton.build(vc.centres, vc.pairs, tube)
    radii = skeleton.surface_radii(sk, pts, vc.point_voxel)
    xyz = sk.node_xyz
    on_stem = (np.hypot(xyz[:, 0], xyz[:, 1]) < 0.002) & (xyz[:, 2] > 0.01) & (xyz[:, 2] < 0.07)
    on_branch = (xyz[:, 0] > 0.02) & (xyz[:, 0] < 0.07)
    assert on_stem.sum() >= 5 and on_branch.sum() >= 5
    assert abs(np.median(radii[on_stem]) - 0.004) < 0.001
    assert abs(np.median(radii[on_branch]) - 0.0015) < 0.0004
    # what it replaces: the spread of voxel centroids misses the branch by more than that
    assert abs(np.median(sk.node_radius[on_branch]) - 0.0015) > 0.0004
