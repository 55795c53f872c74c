"""Joining blade cells that a false petiole end cut out of one blade, and keeping apart the
cells of two blades (a neck or a crease between them); the petiole end nearest the root."""

from types import SimpleNamespace

import numpy as np
from test_normsplit import _blade  # the same synthetic blades as the split tests

from reconstruction.twin import attach, rejoin, segment


def _seed_split(points, seeds):
    """The voxel cloud, one region over all its voxels, and split_by_seeds' cells."""
    vc = segment.voxel_features(points, None)
    reg = np.zeros(len(vc.centres), dtype=np.int64)
    cut = segment.split_by_seeds(vc, reg, {0: [np.asarray(s) for s in seeds]},
                                 attach.PETIOLE_END + segment.LINK)
    assert len(np.unique(cut)) == 2  # the seeds did cut it
    return vc, reg, cut


X, Y, Z = np.eye(3)


def test_one_blade_cut_by_a_false_petiole_end_is_joined_again():
    # a 10 × 4 cm blade 12 cm out from the axis; a tube end at its base and another (a
    # midrib ridge read as tube) halfway along it: the Voronoi cut runs across the blade
    rng = np.random.default_rng(0)
    c = np.array([0.0, 0.12, 0.2])
    pts = _blade(rng, c, Y, X, 0.05, 0.02)
    vc, reg, cut = _seed_split(pts, [c - 0.05 * Y, c + 0.002 * Y])
    assert len(np.unique(rejoin.join_cells(vc, reg, cut))) == 1


def test_two_blades_touching_along_a_short_seam_stay_apart():
    # side by side in one plane, pointing out from the axis, overlapping along 2 cm of
    # their edges (a neck), each with its petiole end at its base
    rng = np.random.default_rng(1)
    a = _blade(rng, np.array([-0.0155, 0.12, 0.2]), Y, X, 0.04, 0.015)
    b = _blade(rng, np.array([0.0155, 0.15, 0.2]), Y, X, 0.04, 0.015)
    vc, reg, cut = _seed_split(np.concatenate([a, b]), [[-0.0155, 0.08, 0.2],
                                                        [0.0155, 0.11, 0.2]])
    np.testing.assert_array_equal(rejoin.join_cells(vc, reg, cut), cut)


def test_two_blades_meeting_at_a_crease_along_a_long_seam_stay_apart():
    # no neck (they share a 6 cm edge, running out from the axis) but 40° between them
    rng = np.random.default_rng(2)
    u, v = np.meshgrid(np.arange(0, 0.04, 0.001), np.arange(-0.03, 0.03, 0.001))
    u, v = u.ravel(), v.ravel()
    t = np.deg2rad(40.0)
    o = np.array([0.0, 0.12, 0.2])
    a = o + np.stack([u, v, np.zeros_like(u)], 1)
    b = o + np.stack([-u * np.cos(t) - 0.002, v, u * np.sin(t)], 1)
    pts = np.concatenate([a, b]) + rng.normal(0, 3e-4, (2 * len(u), 3))
    vc, reg, cut = _seed_split(pts, [o + 0.04 * X, o + np.array([-0.04 * np.cos(t), 0,
                                                                 0.04 * np.sin(t)])])
    assert rejoin.seam_angle(vc, *(np.nonzero(cut == r)[0] for r in np.unique(cut))) > \
        np.deg2rad(30.0)
    assert len(np.unique(rejoin.join_cells(vc, reg, cut))) == 2


def test_cells_another_test_split_are_never_joined():
    rng = np.random.default_rng(0)
    c = np.array([0.0, 0.12, 0.2])
    vc, reg, cut = _seed_split(_blade(rng, c, Y, X, 0.05, 0.02),
                               [c - 0.05 * Y, c + 0.002 * Y])
    assert len(np.unique(rejoin.join_cells(vc, reg, cut, apart=reg))) == 2


def test_the_petiole_end_is_the_tube_end_nearest_the_root_along_the_plant():
    blade = np.stack(np.meshgrid(np.arange(0, 0.06, 0.0025), np.arange(0, 0.02, 0.0025)),
                     -1).reshape(-1, 2)
    blade = np.c_[blade, np.zeros(len(blade))]
    # tube ends: the petiole's, 4 mm before the base; a ridge's, 1 mm over the blade's middle
    sk = SimpleNamespace(node_xyz=np.array([[-0.004, 0.01, 0.0], [0.03, 0.01, 0.001]]))
    assert np.allclose(attach.petiole_end(blade, sk, [0, 1]), sk.node_xyz[1])  # the closest
    order = np.array([0.10, 0.16])  # m along the plant from the root
    assert np.allclose(attach.petiole_end(blade, sk, [0, 1], order), sk.node_xyz[0])
    far = SimpleNamespace(node_xyz=np.array([[-0.02, 0.01, 0.0]]))
    assert attach.petiole_end(blade, far, [0], np.array([0.1])) is None


def _thinned(rng, pts, keep):
    return pts[rng.random(len(pts)) < keep]


def test_a_sparse_blade_cut_by_a_false_petiole_end_is_joined_again():
    # the blade of the first test at under a quarter of its points: fewer links per voxel
    # than normsplit's density gate (9), yet the surface runs on across the cut
    rng = np.random.default_rng(0)
    c = np.array([0.0, 0.12, 0.2])
    pts = _thinned(rng, _blade(rng, c, Y, X, 0.05, 0.02), 0.23)
    vc, reg, cut = _seed_split(pts, [c - 0.05 * Y, c + 0.002 * Y])
    assert 2.0 * len(vc.pairs) / len(vc.centres) < 9.0  # sparser than the gate
    assert len(np.unique(rejoin.join_cells(vc, reg, cut))) == 1


def test_two_sparse_blades_touching_along_a_short_seam_stay_apart():
    # the neck of the second test at the same sparse density: holes only narrow the cut
    rng = np.random.default_rng(0)
    a = _blade(rng, np.array([-0.0155, 0.12, 0.2]), Y, X, 0.04, 0.015)
    b = _blade(rng, np.array([0.0155, 0.15, 0.2]), Y, X, 0.04, 0.015)
    pts = _thinned(rng, np.concatenate([a, b]), 0.23)
    vc, reg, cut = _seed_split(pts, [[-0.0155, 0.08, 0.2], [0.0155, 0.11, 0.2]])
    np.testing.assert_array_equal(rejoin.join_cells(vc, reg, cut), cut)
