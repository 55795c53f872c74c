"""Hand-eye calibration: the closed form + refinement recover known transforms; bad input is
refused with a typed error; on the simulated station a few board views meet the target."""

import cv2
import numpy as np
import pytest

from drivers.interfaces import CameraIntrinsics
from plans.collision_world import CollisionWorld
from plans.hand_eye import (
    BoardNotSeen,
    BoardView,
    HandEyeError,
    TooFewPoses,
    camera_guess,
    keep_out_plant,
    pose_error,
    presentation_poses,
    run_hand_eye,
    solve_hand_eye,
)
from plans.hand_eye_board import BoardConfigError, load_calibration_board
from plans.kinematics import IKSolver
from plans.robot_model import RobotModel

K = CameraIntrinsics(1280, 720, 880.0, 880.0, 641.5, 358.7, (0.06, -0.11, 0.0, 0.0, 0.03))


def _pose(rvec, t):
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, float))[0]
    T[:3, 3] = t
    return T


def _truth(seed=0, n=8):
    """Board poses in front of the camera, facing it within ~30°; the flange poses they imply."""
    rng = np.random.default_rng(seed)
    T_base_cam = _pose([0.3, -2.0, 0.5], [0.4, -0.5, 0.3])
    T_flange_board = _pose([1.5, 0.1, 0.2], [-0.03, -0.01, 0.08])
    T_cb = [_pose(rng.normal(0, 0.3, 3), [rng.uniform(-0.08, 0.05), rng.uniform(-0.05, 0.03),
                                          rng.uniform(0.25, 0.35)]) for _ in range(n)]
    T_bf = [T_base_cam @ T @ np.linalg.inv(T_flange_board) for T in T_cb]
    return T_base_cam, T_flange_board, T_bf, T_cb


def test_exact_poses_recover_both_transforms():
    T_base_cam, T_fb, T_bf, T_cb = _truth()
    r = solve_hand_eye(T_bf, T_cb)
    p, a = pose_error(r.T_base_cam, T_base_cam)
    assert p < 1e-9 and a < 1e-5  # degrees; arccos near 1 keeps ~1e-6
    p, a = pose_error(r.T_flange_board, T_fb)
    assert p < 1e-9 and a < 1e-5  # degrees; arccos near 1 keeps ~1e-6


def test_pixel_refinement_beats_noisy_pnp_poses():
    """Corners projected through the lens with 0.2 px noise: the fit lands within 0.5 mm."""
    T_base_cam, T_fb, T_bf, T_cb = _truth(seed=3, n=10)
    board = load_calibration_board()
    P = board.corners_board()
    rng = np.random.default_rng(1)
    views, noisy = [], []
    for T in T_cb:
        px, _ = cv2.projectPoints(P, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K.K, K.dist_coeffs)
        img = px.reshape(-1, 2) + rng.normal(0, 0.2, (len(P), 2))
        ok, rv, tv = cv2.solvePnP(P, img, K.K, K.dist_coeffs, flags=cv2.SOLVEPNP_IPPE)
        Tm = _pose(rv.ravel(), tv.ravel())
        views.append(BoardView(np.arange(len(P)), img, P, Tm, 0.2))
        noisy.append(Tm)
    r = solve_hand_eye(T_bf, noisy, views=views, intrinsics=K)
    p, a = pose_error(r.T_base_cam, T_base_cam)
    assert p < 5e-4 and a < 0.05
    assert 0.1 < r.rms_px < 0.3


def test_too_few_poses_is_a_typed_error():
    _, _, T_bf, T_cb = _truth(n=3)
    with pytest.raises(TooFewPoses, match="3 usable board view"):
        solve_hand_eye(T_bf, T_cb)


def test_rotation_about_one_axis_only_is_refused():
    T_base_cam, T_fb, _, _ = _truth()
    T_bf = [_pose([0, 0, 0.2 * k], [0.3 + 0.01 * k, 0, 0.3]) for k in range(6)]
    T_cb = [np.linalg.inv(T_base_cam) @ T @ T_fb for T in T_bf]
    with pytest.raises(HandEyeError, match="degenerate"):
        solve_hand_eye(T_bf, T_cb)


def test_mismatched_or_non_rigid_input_is_refused():
    _, _, T_bf, T_cb = _truth()
    with pytest.raises(HandEyeError, match="8 flange poses but 7"):
        solve_hand_eye(T_bf, T_cb[:7])
    bad = [T.copy() for T in T_cb]
    bad[2][:3, :3] *= 1.1
    with pytest.raises(HandEyeError, match=r"T_cam_board\[2\] is not a rigid"):
        solve_hand_eye(T_bf, bad)


def test_bad_board_file_names_the_field(tmp_path):
    p = tmp_path / "board.yaml"
    p.write_text("squares_x: 5\nsquares_y: 4\nsquare: 0.014\nmarker: 0.01\n"
                 "dictionary: DICT_4X4_50\nT_flange_board: [[1,0,0,0],[0,1,0,0],[0,0,1,0],"
                 "[0,0,0,1]]\n")
    with pytest.raises(BoardConfigError, match="missing field 'first_id'"):
        load_calibration_board(p)


# ---- on the simulated station ---------------------------------------------------------------


@pytest.fixture()
def sim_station(station_cfg):
    from sim.station import build_sim_station

    st = build_sim_station(station_cfg, plant_name="croton")
    st.world.move_plant("inspection")
    with st:
        yield st


def _world(site):
    robot = RobotModel(T_world_base=site.T_world_base)
    world = CollisionWorld(robot, site.obstacles, clearance=site.clearance,
                           self_clearance=site.self_clearance, workspace=site.workspace)
    keep_out_plant(world, site.turntable_position)
    return world


def test_sim_hand_eye_with_four_views_meets_the_target(sim_station, site):
    from sim.arm_marker import mount_calibration_board

    mount = mount_calibration_board(sim_station, seed=5)
    world, board = _world(site), load_calibration_board()
    cam, arm = sim_station.inspection_camera, sim_station.arm
    q_home = arm.joint_positions()
    qs = presentation_poses(world, IKSolver(world.robot, seed=1), board,
                            camera_guess(world, site.turntable_position), cam.intrinsics, q_home,
                            count=4, seed=1)
    assert len(qs) == 4
    run = run_hand_eye(arm, cam, world, board, qs)
    assert all(run.seen)
    T_true = np.linalg.inv(arm.T_world_base) @ cam.camera.T_world_cam
    p, a = pose_error(run.result.T_base_cam, T_true)
    assert p < 2e-3 and a < 0.2
    p, a = pose_error(run.result.T_flange_board, mount.T_flange_board_true)
    assert p < 2e-3 and a < 0.5
    np.testing.assert_allclose(arm.joint_positions(), q_home, atol=1e-9)  # back where it began


def test_sim_no_board_mounted_is_board_not_seen(sim_station, site):
    world, board = _world(site), load_calibration_board()
    q = sim_station.arm.joint_positions()
    with pytest.raises(BoardNotSeen, match="none of 2 views"):
        run_hand_eye(sim_station.arm, sim_station.inspection_camera, world, board, [q, q])


def test_result_file_round_trip_and_bad_file(tmp_path):
    from plans.hand_eye import read_T_base_cam, write_hand_eye

    T_base_cam, _, T_bf, T_cb = _truth()
    r = solve_hand_eye(T_bf, T_cb)
    write_hand_eye(r, tmp_path / "hand_eye.json")
    np.testing.assert_allclose(read_T_base_cam(tmp_path / "hand_eye.json"), T_base_cam,
                               atol=1e-6)
    (tmp_path / "bad.json").write_text('{"T_base_cam": [[1, 0], [0, 1]]}')
    with pytest.raises(HandEyeError, match="not a rigid"):
        read_T_base_cam(tmp_path / "bad.json")
    with pytest.raises(FileNotFoundError, match="no hand-eye calibration file"):
        read_T_base_cam(tmp_path / "missing.json")
