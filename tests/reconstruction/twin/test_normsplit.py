"""Splitting a blade region whose normals form two creased groups (leaves lying against each
other at an angle), and leaving a smoothly bent single blade whole."""

import numpy as np

from reconstruction.twin import segment
from reconstruction.twin.normsplit import split_by_normals


def _grid(rng, u_max, v_half, step=0.001):
    u, v = np.meshgrid(np.arange(0, u_max, step), np.arange(-v_half, v_half, step))
    return u.ravel() + rng.normal(0, 2e-4, u.size), v.ravel()


def _regions(points):
    vc = segment.voxel_features(points, None)
    return vc, split_by_normals(vc, np.zeros(len(vc.centres), dtype=np.int64))


def test_two_blades_meeting_at_a_crease_split_into_two():
    rng = np.random.default_rng(0)
    u, v = _grid(rng, 0.06, 0.02)
    a = np.stack([u, v, np.zeros_like(u)], 1)  # flat blade, normal z
    t = np.deg2rad(40.0)  # the second blade leaves the shared edge 40° up
    b = np.stack([-u * np.cos(t), v, u * np.sin(t)], 1)
    b[:, 0] -= 0.004  # touching, not sharing points
    pts = np.concatenate([a, b]) + rng.normal(0, 3e-4, (2 * len(a), 3))
    vc, reg = _regions(pts)
    assert len(np.unique(reg)) == 2
    side = vc.centres[:, 0] > -0.002  # which blade each voxel lies on
    for r in np.unique(reg):
        m = reg == r
        purity = max(side[m].mean(), 1 - side[m].mean())
        assert purity > 0.9 and m.sum() > 0.35 * len(reg)


def test_a_smoothly_bent_blade_stays_whole():
    # (blades bent through more than ~50° are split too: a known limit, see normsplit)
    rng = np.random.default_rng(1)
    u, v = _grid(rng, 0.08, 0.02)
    radius = 0.08 / np.deg2rad(40.0)  # bent through 40° along its length, no crease
    ang = u / radius
    pts = np.stack([radius * np.sin(ang), v, radius * (1 - np.cos(ang))], 1)
    pts += rng.normal(0, 3e-4, pts.shape)
    _, reg = _regions(pts)
    assert len(np.unique(reg)) == 1


def _blade(rng, centre, axis, side, half_len, half_wid, step=0.001):
    """Points of an elliptic flat blade (1 point per step²)."""
    u, v = np.meshgrid(np.arange(-half_len, half_len, step), np.arange(-half_wid, half_wid, step))
    u, v = u.ravel(), v.ravel()
    keep = (u / half_len) ** 2 + (v / half_wid) ** 2 <= 1
    p = centre + u[keep, None] * axis + v[keep, None] * side
    return p + rng.normal(0, 3e-4, p.shape)


def _purity(vc, reg, truth_of_voxel):
    ids = np.unique(reg)
    assert len(ids) == 2
    for r in ids:
        t = truth_of_voxel[reg == r]
        assert max(t.mean(), 1 - t.mean()) > 0.9


def test_two_blades_from_one_node_in_a_v_split_at_a_small_angle():
    rng = np.random.default_rng(2)
    out = []
    for sgn in (1.0, -1.0):
        th, tilt = np.deg2rad(35.0) * sgn, np.deg2rad(8.0) * sgn  # spread apart, 16° between
        axis = np.array([np.cos(th), np.sin(th), 0.0])
        side = np.array([-np.sin(th) * np.cos(tilt), np.cos(th) * np.cos(tilt), np.sin(tilt)])
        out.append(_blade(rng, 0.032 * axis, axis, side, 0.032, 0.012))
    vc, reg = _regions(np.concatenate(out))
    _purity(vc, reg, vc.centres[:, 1] > 0)


def test_two_coplanar_blades_touching_at_their_ends_split_into_two_lobes():
    # same plane, same normal: only the outline (an L, not one blade) and the narrow contact
    # tell them apart
    rng = np.random.default_rng(3)
    x, y = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    a = _blade(rng, np.array([-0.029, 0, 0]), x, y, 0.03, 0.01)
    b = _blade(rng, np.array([0.0, 0.029, 0]), y, -x, 0.03, 0.01)
    vc, reg = _regions(np.concatenate([a, b]))
    _purity(vc, reg, vc.centres[:, 0] + vc.centres[:, 1] > 0)  # the L's two arms


def test_one_blade_is_not_split_into_lobes():
    rng = np.random.default_rng(5)
    vc, reg = _regions(_blade(rng, np.zeros(3), np.array([1.0, 0, 0]),
                              np.array([0, 1.0, 0]), 0.04, 0.015))
    assert len(np.unique(reg)) == 1


def test_small_blade_shape_test_tells_blade_from_petiole_and_apex():
    from reconstruction.twin.tipblade import is_small_blade

    rng = np.random.default_rng(4)
    x, y = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    blade = _blade(rng, np.zeros(3), x, y, 0.007, 0.003)  # 1.4 × 0.6 cm
    t = rng.uniform(0, 2 * np.pi, 300)
    petiole = np.stack([rng.uniform(0, 0.015, 300), 0.0015 * np.cos(t), 0.0015 * np.sin(t)], 1)
    d = rng.normal(size=(300, 3))
    apex = 0.004 * d / np.linalg.norm(d, axis=1, keepdims=True)
    apex[:, 2] = np.abs(apex[:, 2])  # a bud: a hemisphere
    assert is_small_blade(blade)
    assert not is_small_blade(petiole)
    assert not is_small_blade(apex)
    assert not is_small_blade(blade[:10])  # too few points


def test_two_lobes_split_is_the_same_every_call():
    """ARPACK starts from a random vector unless given one: the same cloud must split the
    same way every time (a resumed run's twin must equal the uninterrupted run's)."""
    from reconstruction.twin.normsplit import two_lobes

    rng = np.random.default_rng(3)
    x, y = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    a = _blade(rng, np.array([-0.029, 0, 0]), x, y, 0.03, 0.01)
    b = _blade(rng, np.array([0.0, 0.029, 0]), y, -x, 0.03, 0.01)
    vc, _ = _regions(np.concatenate([a, b]))
    first = two_lobes(vc.centres)
    assert first is not None
    for _ in range(3):
        np.testing.assert_array_equal(two_lobes(vc.centres), first)


def test_two_coplanar_blades_touching_along_a_short_seam_split_at_the_neck(monkeypatch):
    # side by side in one plane, their edges within a link of each other over ~2 cm: same
    # normals and an outline near one blade's (solidity 0.84), so only the neck tells
    from reconstruction.twin import normsplit

    rng = np.random.default_rng(6)
    x, y = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    a = _blade(rng, np.array([0.0, -0.0155, 0]), x, y, 0.04, 0.015)
    b = _blade(rng, np.array([0.03, 0.0155, 0]), x, y, 0.04, 0.015)
    vc, reg = _regions(np.concatenate([a, b]))
    _purity(vc, reg, vc.centres[:, 1] > 0)
    monkeypatch.setattr(normsplit, "BOTTLENECK", 0.0)  # without the neck test: one region
    _, reg = _regions(np.concatenate([a, b]))
    assert len(np.unique(reg)) == 1


def test_a_single_blade_has_no_neck():
    from reconstruction.twin.normsplit import bottleneck

    rng = np.random.default_rng(7)
    for half_len, half_wid in ((0.05, 0.02), (0.03, 0.008), (0.02, 0.012)):
        vc = segment.voxel_features(_blade(rng, np.zeros(3), np.array([1.0, 0, 0]),
                                           np.array([0, 1.0, 0]), half_len, half_wid), None)
        assert bottleneck(vc.centres) is None


def test_a_sparse_blade_is_not_cut_between_its_holes(monkeypatch):
    # 0.2 points/mm²: a quarter of the voxels are empty, and some cut between the holes
    # crosses few links; the neck test needs a dense surface
    from reconstruction.twin import normsplit

    rng = np.random.default_rng(1)
    u = rng.uniform(-1, 1, (2000, 2))
    u = u[(u ** 2).sum(1) <= 1][:628]  # 0.2 points/mm² over a 10 × 4 cm ellipse
    pts = np.c_[u[:, 0] * 0.05, u[:, 1] * 0.02, rng.normal(0, 3e-4, len(u))]
    cen = segment.voxel_features(pts, None).centres
    assert normsplit.bottleneck(cen) is None
    monkeypatch.setattr(normsplit, "BOTTLENECK_MIN_LINKS", 0.0)
    assert normsplit.bottleneck(cen) is not None  # what the density gate prevents
