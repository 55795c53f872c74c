"""The ring tool is drawn where the simulated arm holds it: in the inspection camera's images
and hence in the true coverage (a blade point behind the ring is not visible)."""

import numpy as np
import pytest

from plans.kinematics import IKSolver
from plans.robot_model import RobotModel
from plans.site import load_inspection_site
from sim import ids
from sim.coverage_truth import true_visibility
from sim.station import build_sim_station
from station.station_file import load_station_file

RING_TUBE_CENTRE = 0.029  # m, ring_tool.yaml: inner_radius + tube_radius


@pytest.fixture(scope="module")
def station():
    cfg = load_station_file().data
    st = build_sim_station(cfg, plant_name="croton")
    st.world.move_plant("inspection")
    with st:
        yield st, load_inspection_site(cfg)


def _visible_blade_point(st):
    """A leaf-top sample the camera sees (the arm parked), and its leaf."""
    cam = st.inspection_camera
    best = None
    for lf in st.world.plant.leaves:
        P, w, vis = true_visibility(st.world, cam, lf.leaf_id, "top", spacing=4e-3)
        if vis.sum() and (best is None or vis.sum() > best[2]):
            i = np.flatnonzero(vis)
            c = P[i].mean(0)
            best = (lf.leaf_id, P[i[np.argmin(np.linalg.norm(P[i] - c, axis=1))]], vis.sum())
    assert best is not None
    return best[0], best[1]


def _q_ring_on_ray(st, site, P):
    """Joints that put the ring's tube across the camera ray to ``P``, 70 % of the way there,
    the ring facing the camera and its handle coming from the arm's side."""
    C = st.inspection_camera.camera.T_world_cam[:3, 3]
    Q = C + 0.7 * (P - C)
    z = (C - P) / np.linalg.norm(C - P)
    x = np.array([-1.0, 0.0, 0.0])  # the arm stands at +x: the handle points away from it
    x -= (x @ z) * z
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = Q - RING_TUBE_CENTRE * x  # Q is the ring's tip, away from the handle
    robot = RobotModel(T_world_base=site.T_world_base)
    return IKSolver(robot, seed=1).solve(T, st.arm.current_q()).q, Q


def test_ring_drawn_where_the_arm_holds_it_and_hides_the_blade_behind(station):
    st, site = station
    arm, cam, world = st.arm, st.inspection_camera, st.world
    q_home = arm.current_q()
    leaf_id, P = _visible_blade_point(st)
    q, Q = _q_ring_on_ray(st, site, P)
    uq, vq = np.rint(cam.camera.project(Q[None])[0]).astype(int)

    def pixel_and_visibility():
        cam.capture()
        img = world.last_truth[cam.name].ids
        Pv, _, vis = true_visibility(world, cam, leaf_id, "top", spacing=4e-3)
        k = np.argmin(np.linalg.norm(Pv - P, axis=1))
        return img, int(img[vq, uq]), bool(vis[k])

    img0, px0, vis0 = pixel_and_visibility()
    assert px0 != ids.TOOL and vis0  # parked: the leaf point shows
    try:
        arm.teleport(q)
        img1, px1, vis1 = pixel_and_visibility()
    finally:
        arm.teleport(q_home)
    assert px1 == ids.TOOL  # the ring's tip is drawn on the ray to the blade point
    assert not vis1  # and the true coverage counts it as an occluder
    # the whole tool shows (ring and handle: a few hundred pixels at this distance), and only
    # the held tool's pixels changed
    assert (img1 == ids.TOOL).sum() > 300
    assert ((img1 == ids.TOOL) & (img0 == ids.TOOL)).sum() < 0.1 * (img1 == ids.TOOL).sum()
    # parked again: the cached scene follows the arm back
    img2, px2, vis2 = pixel_and_visibility()
    assert px2 == px0 and vis2
    assert np.array_equal(img2 == ids.TOOL, img0 == ids.TOOL)


def test_scan_cameras_do_not_see_the_arm(station):
    st, _ = station
    for s in st.stereo_cameras:
        s.left.capture()
        assert not (st.world.last_truth[s.left.name].ids == ids.TOOL).any()
