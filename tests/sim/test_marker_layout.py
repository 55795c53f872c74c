"""The controller's marker layout (reconstruction/marker_layout.py) matches what the sim prints."""

import numpy as np

from reconstruction.marker_layout import POT_TAGS, TURNTABLE_RING, marker_corners_local
from sim.plants.generator import build_plant
from sim.render.markers import marker_corners_local as sim_corners_local
from sim.render.markers import marker_corners_world
from sim.render.props import turntable_marker_specs


def test_turntable_ring_matches_the_sim_props():
    specs = turntable_marker_specs()
    assert TURNTABLE_RING.ids == tuple(s.marker_id for s in specs)
    for s in specs:
        assert s.dictionary == TURNTABLE_RING.dictionary
        assert s.size == TURNTABLE_RING.size
        np.testing.assert_allclose(TURNTABLE_RING.T_turntable_marker(s.marker_id),
                                   s.T_parent_marker, atol=1e-12)
        np.testing.assert_allclose(TURNTABLE_RING.corners_turntable(s.marker_id),
                                   marker_corners_world(s, np.eye(4)), atol=1e-12)


def test_corner_convention_matches_the_renderer():
    spec = turntable_marker_specs()[0]
    np.testing.assert_allclose(marker_corners_local(spec.size), sim_corners_local(spec))


def test_pot_tags_match_the_sim_plants():
    for name in ("pepper-1", "anthurium", "croton"):
        tags = build_plant(name, 0).marker
        assert [m.marker_id for m in tags] == list(POT_TAGS.ids)
        T0 = tags.by_id(POT_TAGS.first_id).T_parent_marker
        np.testing.assert_allclose(T0[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
        d, h = float(np.hypot(*T0[:2, 3])), float(T0[2, 3])
        for m in tags:
            assert (m.dictionary, m.size) == (POT_TAGS.dictionary, POT_TAGS.size)
            np.testing.assert_allclose(POT_TAGS.T_plant_tag(m.marker_id, d, h),
                                       m.T_parent_marker, atol=1e-12)
