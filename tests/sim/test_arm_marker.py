"""The calibration board on the simulated flange: drawn where the arm holds it, found by the
controller's detector at its true pose, gone when unmounted."""

import numpy as np
import pytest

from drivers.interfaces import JointTrajectory
from plans.hand_eye import detect_board, pose_error
from plans.hand_eye_board import load_calibration_board
from sim.arm_marker import BOARD_ID, mount_calibration_board
from sim.station import build_sim_station
from station.station_file import load_station_file


@pytest.fixture()
def station():
    st = build_sim_station(load_station_file().data, plant_name="croton")
    st.world.move_plant("inspection")
    with st:
        yield st


@pytest.fixture(scope="module")
def shown_q():
    """A configuration the planner's pose search picks to show the board to the camera."""
    from drivers.yumi_joint_order import controller_deg_to_urdf_rad
    from plans.collision_world import CollisionWorld
    from plans.hand_eye import camera_guess, keep_out_plant, presentation_poses
    from plans.kinematics import IKSolver
    from plans.robot_model import RobotModel
    from plans.site import load_inspection_site
    from sim.robot_site import HOME_CONTROLLER_DEG

    cfg = load_station_file().data
    site = load_inspection_site(cfg)
    robot = RobotModel(T_world_base=site.T_world_base)
    world = CollisionWorld(robot, site.obstacles, clearance=site.clearance,
                           workspace=site.workspace)
    keep_out_plant(world, site.turntable_position)
    K = build_sim_station(cfg, with_arm=False).inspection_camera.intrinsics
    return presentation_poses(world, IKSolver(robot, seed=2), load_calibration_board(),
                              camera_guess(world, site.turntable_position), K,
                              controller_deg_to_urdf_rad(np.asarray(HOME_CONTROLLER_DEG)),
                              count=1, seed=2)[0]


def test_board_is_drawn_where_the_arm_holds_it_and_detected_at_its_true_pose(station, shown_q):
    mount = mount_calibration_board(station, seed=1)
    station.arm.teleport(shown_q)  # sim only: put the arm there without a trajectory
    cam = station.inspection_camera
    frame = cam.capture()
    ids_img = station.world.last_truth[cam.name].ids
    assert (ids_img == BOARD_ID).sum() > 2000
    v = detect_board(frame.image, cam.intrinsics, mount.board)
    assert v is not None and len(v.corner_ids) == 12
    T_true = np.linalg.inv(cam.camera.T_world_cam) @ mount.T_world_board()
    p, a = pose_error(v.T_cam_board, T_true)
    assert p < 1.5e-3 and a < 1.0
    assert v.rms_px < 0.5


def test_board_follows_the_arm_and_can_be_unmounted(station, shown_q):
    mount = mount_calibration_board(station, seed=1)
    q = shown_q
    station.arm.teleport(q)
    cam = station.inspection_camera
    cam.capture()
    before = station.world.last_truth[cam.name].ids == BOARD_ID
    arm = station.arm
    q1 = q + np.radians([0, 0, 0, 0, 0, 0, 4.0])
    arm.execute(JointTrajectory([0.0, 1.0], [q, q1]))
    cam.capture()
    after = station.world.last_truth[cam.name].ids == BOARD_ID
    assert after.sum() > 2000 and (before ^ after).sum() > 200  # it moved with the flange
    mount.unmount()
    cam.capture()
    assert not (station.world.last_truth[cam.name].ids == BOARD_ID).any()


def test_clamp_error_is_small_and_seeded(station):
    board = load_calibration_board()
    a = mount_calibration_board(station, seed=4)
    p, ang = pose_error(a.T_flange_board_true, board.T_flange_board)
    assert 0 < p < 4e-3 and 0 < ang < 2.0
    b = mount_calibration_board(station, seed=4)
    np.testing.assert_array_equal(a.T_flange_board_true, b.T_flange_board_true)
