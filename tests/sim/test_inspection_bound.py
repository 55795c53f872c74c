"""The no-tool bound of `bench inspection-bound`: a leaf turned about its true hinge."""

import numpy as np
import pytest

from sim.bench.inspection_bound import SIDES, leaf_bound
from sim.coverage_truth import true_coverage
from sim.station import build_sim_station
from sim.world import SimConfigError, rot_z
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


def test_the_held_tool_rests_on_the_blade_hides_part_of_it_and_is_taken_away():
    from sim.bench.inspection_bound import held_tool_bound, ring_on_blade
    from sim.robot_site import HeldTool

    st = build_sim_station(load_station_file().data, plant_name="croton", seed=0)
    with st:
        w, cam = st.world, st.inspection_camera
        w.move_plant("inspection", rot_z(0.3))
        for src in w.scene_sources("inspection"):  # the arm at park is not drawn
            w.remove_scene_source("inspection", src)
        tool = HeldTool(st.arm, st.tool.links)
        w.add_scene_source("inspection", tool)
        leaf = max(w.plant.leaves, key=lambda lf: lf.length)
        b = leaf_bound(w, cam, leaf.leaf_id, np.linspace(0, 2 * np.pi, 8, endpoint=False),
                       np.radians([0.0, 20.0, 35.0]))
        g = np.asarray(b["coverage"])
        i, j = np.unravel_index(np.nanargmax(g), g.shape)
        side = b["sides"][i]
        w.set_turntable_angle("inspection", np.radians(b["thetas_deg"][i]))
        w.mechanics.bend(leaf.leaf_id, (1 if side == "underside" else -1)
                         * np.radians(b["betas_deg"][j]))
        free = true_coverage(w, cam, leaf.leaf_id, side)
        T = ring_on_blade(w, leaf.leaf_id, side, 0.0, 0.0)
        assert T is not None
        # the tube rests on the blade from the tool's side: the ring plane is the blade's,
        # no blade point lies inside the tube, and the nearest is within a millimetre of it
        T_pw = np.linalg.inv(w.T_world_plant()) @ T
        comp = next(c for c in w.plant_components() if c.id == leaf.leaf_id)
        rel = (comp.mesh.vertices - T_pw[:3, 3]) @ T_pw[:3, :3]  # in the TCP frame
        prm = w.mechanics.params
        rc = prm.ring_radius + prm.tube_radius
        d = np.hypot(np.hypot(rel[:, 0], rel[:, 1]) - rc, rel[:, 2])
        assert prm.tube_radius <= d.min() <= prm.tube_radius + 1e-3
        # the slip rule it checks: the tip alone bears it off its edge, the middle does not
        uv = comp.mesh.uv
        mid = np.argmin(np.hypot(uv[:, 0] - 0.5 * uv[:, 0].max(), uv[:, 1]))
        tip = comp.mesh.vertices[[np.argmax(uv[:, 0])]]
        assert w.mechanics.held_by_edge_only(leaf.leaf_id, tip)
        assert not w.mechanics.held_by_edge_only(leaf.leaf_id, comp.mesh.vertices[[mid]])
        # resting on it, the tool does not cut into the blade; a centimetre further it does
        from sim.bench.inspection_bound import tool_touches
        V = comp.mesh.vertices
        assert not tool_touches(tool, T_pw, V, 0.0)
        deeper = T_pw.copy()
        n = w.mechanics.leaf_transform(leaf.leaf_id)[:3, :3] @ leaf.normal  # as turned
        deeper[:3, 3] += 0.01 * (1 if side == "underside" else -1) * n  # toward the blade
        assert tool_touches(tool, deeper, V, 0.0)
        tool.T_world_tcp = T
        held = true_coverage(w, cam, leaf.leaf_id, side)
        assert held < free - 0.01  # the ring hides some of it
        tool.T_world_tcp = None
        assert true_coverage(w, cam, leaf.leaf_id, side) == free
        w.mechanics.reset()
        w.set_turntable_angle("inspection", 0.7)
        best = held_tool_bound(w, cam, leaf.leaf_id, b, tool, cells=2, offsets=(0.0, 0.1),
                               headings=2, level=0.99)
        assert best["cells"] == min(2, int((np.nan_to_num(g) >= 0.99).sum()))
        if best["poses_tried"]:  # the tool only hides: never more than the same turn without it
            assert 0.0 < best["coverage"] <= best["without_tool"] + 1e-9
        assert w.sites["inspection"].angle == 0.7 and tool.T_world_tcp is None
        assert w.mechanics.deflection(leaf.leaf_id) == 0.0
        with pytest.raises(SimConfigError, match="not drawn"):
            w.remove_scene_source("inspection", object())


def test_the_arm_reach_check_takes_its_own_pose_and_refuses_one_out_of_reach_or_in_the_plant():
    from sim.bench.inspection_bound import ArmReach

    cfg = load_station_file().data
    st = build_sim_station(cfg, plant_name="croton", seed=0)
    with st:
        reach = ArmReach(cfg, st.arm, st.tool.links, restarts=10)
        T = st.arm.tcp_pose()  # where the arm holds the tool now
        assert reach(T, np.zeros((0, 3)))
        far = T.copy()
        far[:3, 3] += [3.0, 0.0, 0.0]
        assert not reach(far, np.zeros((0, 3)))
        # a plant point on the arm's forearm at that pose: every solution is refused
        link, a, b, r = next(c for c in st.arm.link_capsules() if c[0] not in st.tool.links)
        assert not reach(T, np.array([0.5 * (a + b)]))
