"""The no-tool bound of `bench inspection-bound`: a leaf turned about its true hinge."""

import numpy as np

from sim.bench.inspection_bound import SIDES, leaf_bound
from sim.coverage_truth import true_coverage
from sim.station import build_sim_station
from sim.world import rot_z
from station.station_file import load_station_file


def test_the_bound_turns_the_leaf_toward_its_hidden_side_and_puts_everything_back():
    st = build_sim_station(load_station_file().data, plant_name="croton", seed=0)
    with st:
        w, cam = st.world, st.inspection_camera
        w.move_plant("inspection", rot_z(0.3))
        leaf = max(w.plant.leaves, key=lambda lf: lf.length)
        w.set_turntable_angle("inspection", 0.7)
        brk = leaf.break_angle
        betas = np.array([0.0, np.radians(30.0), brk + 0.01])
        b = leaf_bound(w, cam, leaf.leaf_id, [0.0, np.pi], betas)
        assert w.sites["inspection"].angle == 0.7
        assert w.mechanics.deflection(leaf.leaf_id) == 0.0
        g = np.asarray(b["coverage"])
        assert g.shape == (2, 3) and np.isnan(g[:, 2]).all()  # past the break angle: not tried
        for k, th in enumerate((0.0, np.pi)):  # at rest the side aimed at is the less seen one
            w.set_turntable_angle("inspection", th)
            rest = {s: true_coverage(w, cam, leaf.leaf_id, s) for s in SIDES}
            assert b["sides"][k] == min(SIDES, key=lambda s: rest[s])
            assert abs(g[k, 0] - rest[b["sides"][k]]) < 1e-9
        assert np.nanmax(g[:, 1]) > np.nanmax(g[:, 0])  # turning it shows the hidden side
