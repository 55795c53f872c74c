"""Reconstruction-surface failure cases: a blade whose petiole hint lies in its middle, a blade
whose narrow base was read as tube, a pot wall that fades out below its true bottom, a stem
chain of one skeleton node, a blade whose short petiole was lost."""

import numpy as np

from reconstruction.twin.assemble import _centre_line
from reconstruction.twin.frame import fit_frame
from reconstruction.twin.measure import measure_leaf
from reconstruction.twin.model import Polyline


def _blade(length, width, n=5000, seed=0):
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, length, 4 * n), rng.uniform(-width / 2, width / 2, 4 * n)
    keep = np.abs(v) <= width / 2 * (1 - (2 * u / length - 1) ** 2)
    p = np.stack([u[keep][:n], v[keep][:n], np.zeros(n)], 1)
    return p + rng.normal(0, 0.0005, p.shape)


def test_a_base_hint_in_the_blade_middle_still_measures_the_whole_blade():
    L, W = 0.08, 0.03
    m = measure_leaf(_blade(L, W), np.array([0.5 * L, 0.0, 0.0]))  # a tube touching mid-blade
    assert abs(m.length - L) < 0.004
    assert min(m.base[0], m.tip[0]) < 0.005 and max(m.base[0], m.tip[0]) > L - 0.005


def test_a_base_hint_inside_the_outline_near_the_base_is_not_the_blade_base():
    # a stem passing under the blade 2.2 cm in from its base: the path from there to the tip
    # is 0.73 of the blade's diameter, which the 0.7-share rule takes for a base; but the
    # hint lies inside the outline (a petiole meets its blade at the edge)
    L, W = 0.08, 0.03
    m = measure_leaf(_blade(L, W), np.array([0.022, 0.0, 0.0]))
    assert abs(m.length - L) < 0.004
    assert min(m.base[0], m.tip[0]) < 0.005
    edge = measure_leaf(_blade(L, W), np.array([-0.001, 0.0, 0.0]))  # at the edge: kept
    assert edge.base[0] < 0.005 and abs(edge.length - L) < 0.004


def test_a_petiole_end_behind_the_blade_in_line_adds_the_missing_base():
    L, W = 0.08, 0.03
    p = _blade(L, W)
    cut = p[p[:, 0] > 0.012]  # the blade's narrow first 1.2 cm became tube
    m = measure_leaf(cut, np.array([0.0, 0.0, 0.0]))  # the petiole ends where the blade starts
    assert abs(m.length - L) < 0.004
    side = measure_leaf(cut, np.array([0.014, 0.02, 0.0]))  # beside the base: not in line
    assert side.length < L - 0.012 + 0.002  # the 2 cm gap is not added
    near = measure_leaf(p, np.array([-0.002, 0.0, 0.0]))  # 2 mm: the voxel grid's gap
    assert abs(near.length - L) < 0.004 and near.length < m.length + 0.001


def _fading_pot(fade, seed=0):
    """A 12 cm pot (r 5.5 → 7.5 cm, bottom at z = 0) whose wall goes on ``fade`` m under its
    bottom with a density falling linearly to nothing (a reconstruction's bleed)."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(-fade, 0.12, 40000)
    keep = (z >= 0) | (rng.random(len(z)) < (z + fade) / max(fade, 1e-9))
    z = z[keep]
    th = rng.uniform(0, 2 * np.pi, len(z))
    r = 0.055 + (0.075 - 0.055) * np.clip(z, 0, None) / 0.12
    p = np.stack([r * np.cos(th), r * np.sin(th), z], 1)
    return p + rng.normal(0, 0.0005, p.shape)


def test_a_wall_fading_out_under_the_pot_keeps_the_bottom_near_the_edge():
    f = fit_frame(_fading_pot(0.008))
    assert abs(f.origin[2]) < 0.004  # the fading foot reaches −8 mm (linear: 0.7 at −2.4 mm)
    f = fit_frame(_fading_pot(0.0))  # a sharp edge stays where it is
    assert abs(f.origin[2]) < 0.001


def test_a_one_node_stem_gets_a_centre_line_through_its_points():
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 0.02, 500)
    th = rng.uniform(0, 2 * np.pi, 500)
    axis = np.array([0.0, 0.6, 0.8])
    e1 = np.array([1.0, 0.0, 0.0])
    e2 = np.cross(axis, e1)
    pts = np.array([0.01, 0.0, 0.1]) + np.outer(t, axis) + 0.002 * (
        np.outer(np.cos(th), e1) + np.outer(np.sin(th), e2))
    pl = _centre_line(Polyline(pts[:1].copy(), np.array([0.002])), pts)
    assert len(pl.points) == 2 and np.allclose(pl.radius, 0.002)
    d = pl.points[1] - pl.points[0]
    assert abs(d @ axis) / np.linalg.norm(d) > 0.99 and d[2] > 0  # along the tube, upward
    assert 0.017 < np.linalg.norm(d) < 0.021
    two = Polyline(pts[:2].copy(), np.array([0.002, 0.002]))
    assert _centre_line(two, pts) is two  # a real centre line is left alone


def test_a_blade_whose_short_petiole_was_lost_is_still_a_leaf():
    # a 6 × 3 cm blade 3 cm from the nearest tube (the reconstruction lost its petiole)
    from reconstruction.twin import detect

    rng = np.random.default_rng(0)
    u = rng.uniform(-1, 1, (4000, 2))
    u = u[(u ** 2).sum(1) <= 1]
    pts = np.c_[0.03 * u[:, 0], 0.015 * u[:, 1], rng.normal(0, 3e-4, len(u))]

    def score(dist):
        return detect.leaf_score(detect.Segment(0, pts, "blade", attached=False,
                                                stem_distance=dist, stem_offset=dist), True)

    assert score(0.03) > 0
    assert score(0.06) == 0  # farther than a short petiole reaches: a loose fragment


def test_two_blades_stacked_closer_than_the_widened_ball_stay_sheets():
    # thin stems make up most of the cloud, so the median spread (a stem's) widens the ball
    # past the 9 mm between two stacked blades; at the base ball they are flat
    from reconstruction.twin import segment

    rng = np.random.default_rng(0)

    def blade(z, n=3000):
        u = rng.uniform(-1, 1, (2 * n, 2))
        u = u[(u ** 2).sum(1) <= 1][:n]
        return np.c_[0.03 * u[:, 0], 0.015 * u[:, 1], z + rng.normal(0, 2e-4, len(u))]

    def stem(x, n=6000, r=0.0025):
        t, h = rng.uniform(0, 2 * np.pi, n), rng.uniform(-0.1, 0.1, n)
        return np.c_[x + r * np.cos(t), r * np.sin(t), h]

    pts = np.concatenate([blade(0.0), blade(0.009), stem(0.05), stem(0.07), stem(-0.05)])
    vc = segment.voxel_features(pts, None)
    on_blade = np.abs(vc.centres[:, 0]) < 0.025
    assert vc.sheet[on_blade].mean() > 0.95
    assert vc.sheet[~on_blade].mean() < 0.15  # the stems stay tubes


def test_a_base_picked_at_the_outer_end_is_flipped_to_the_end_nearer_the_axis():
    # a blade growing out from the plant's axis along +x, 4 to 12 cm out; a tube end under its
    # drooping tip was taken for its petiole's end
    from reconstruction.twin import attach

    L, W = 0.08, 0.03
    p = _blade(L, W) + [0.04, 0.0, 0.2]
    m = measure_leaf(p, np.array([0.121, 0.0, 0.2]))
    assert m.base[0] > 0.11 and attach.tip_nearer_axis(m)
    flipped = measure_leaf(p, m.tip)  # what assemble does then
    assert flipped.base[0] < 0.05 and not attach.tip_nearer_axis(flipped)
    assert abs(flipped.length - L) < 0.004
    # across the radial direction both ends are about as far out: the hint decides
    side = measure_leaf(_blade(L, W) + [-0.04, 0.10, 0.2], np.array([0.041, 0.10, 0.2]))
    assert side.base[0] > 0.03 and not attach.tip_nearer_axis(side)


def test_a_pot_wall_or_soil_the_frame_missed_is_not_a_leaf():
    # a dark pot's smeared wall can stop the ring fits low: what is left of the wall wraps
    # round the axis at one radius, the soil surrounds it; a blade beside the pot does neither
    from reconstruction.twin.detect import pot_or_soil

    rng = np.random.default_rng(0)
    a, z = rng.uniform(0, 2 * np.pi / 3, 3000), rng.uniform(0.06, 0.11, 3000)
    r = 0.058 + rng.normal(0, 0.003, 3000)
    wall = np.c_[r * np.cos(a), r * np.sin(a), z]  # a third of the way round, ±3 mm
    d = rng.uniform(-1, 1, (6000, 2))
    d = d[(d ** 2).sum(1) <= 1] * 0.055
    soil = np.c_[d, 0.095 + rng.normal(0, 0.001, len(d))]
    blade = _blade(0.08, 0.04) + [0.03, -0.02, 0.12]  # lying out from near the axis
    upright = np.c_[0.06 + rng.normal(0, 3e-4, 3000), rng.uniform(-0.02, 0.02, (3000, 2))]
    assert pot_or_soil(wall)
    assert pot_or_soil(soil)
    assert not pot_or_soil(blade)
    assert not pot_or_soil(upright)  # a blade facing the axis is not a wall
    assert not pot_or_soil(_blade(0.06, 0.03) - [0.03, 0.0, -0.2])  # level, over the apex
