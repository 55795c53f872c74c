"""ChArUco intrinsics and stereo extrinsics, from boards rendered by the simulator."""

import cv2
import numpy as np
import pytest

from drivers.interfaces import CameraIntrinsics
from reconstruction.calibration import CalibrationError, pose_error
from reconstruction.intrinsics import (
    CharucoSpec,
    calibrate_intrinsics,
    detect_board,
    stereo_extrinsics,
    stereo_from_ring,
)
from sim.bench.calibration import BOARD_CENTRES, T_cam_board, render_board_pairs
from sim.render.camera import PinholeCamera

SPEC = CharucoSpec()
LEFT = CameraIntrinsics(640, 360, 266.2, 266.2, 321.1, 178.6,
                        (-0.043, 0.018, 0.0002, -0.0003, -0.004))
RIGHT = CameraIntrinsics(640, 360, 266.0, 266.0, 318.4, 181.2,
                         (-0.041, 0.017, -0.0001, 0.0002, -0.004))
BASELINE = 0.12


def _rot(r):
    return cv2.Rodrigues(np.asarray(r, float))[0]


@pytest.fixture(scope="module")
def boards():
    """Eight board poses seen by a left and a right eye (right at +baseline along left x)."""
    T_wl = np.eye(4)
    T_wl[:3, :3], T_wl[:3, 3] = _rot([-np.pi / 2, 0, 0]), [0.0, -0.45, 0.25]
    T_lr = np.eye(4)
    T_lr[0, 3] = BASELINE
    cams = PinholeCamera(LEFT, T_wl), PinholeCamera(RIGHT, T_wl @ T_lr)
    T_lb = [T_cam_board(i, SPEC) for i in range(len(BOARD_CENTRES))]
    return render_board_pairs(*cams, SPEC), T_lr, cams, T_lb


def test_board_corners_are_found_where_the_renderer_put_them(boards):
    pairs, _, cams, T_lb = boards
    v = detect_board(pairs[0][0], SPEC)
    assert v is not None and len(v.ids) >= 10
    truth = _project_board(cams[0], T_lb[0], v.obj_pts)
    assert np.median(np.linalg.norm(truth - v.img_pts, axis=1)) < 0.4


def _project_board(cam, T_cam_board, obj):
    T_wb = cam.T_world_cam @ T_cam_board
    return cam.project(obj @ T_wb[:3, :3].T + T_wb[:3, 3])


def test_intrinsics_recovered(boards):
    pairs, _, _, T_lb = boards
    cal = calibrate_intrinsics([left for left, _ in pairs], SPEC)
    K = cal.intrinsics
    assert cal.views_used == list(range(8)) and cal.rms_px < 0.5
    assert abs(K.fx / LEFT.fx - 1) < 0.005 and abs(K.fy / LEFT.fy - 1) < 0.005, K
    assert abs(K.cx - LEFT.cx) < 2.0 and abs(K.cy - LEFT.cy) < 2.0, K
    # what matters: the estimated lens (with its own pose per board) explains exact
    # projections of the boards through the true lens
    obj = SPEC.board().getChessboardCorners().astype(np.float64)
    d = []
    for T in T_lb:
        r, t = cv2.Rodrigues(T[:3, :3])[0], T[:3, 3]
        true_px = cv2.projectPoints(obj, r, t, LEFT.K, LEFT.dist_coeffs)[0]
        _, r2, t2 = cv2.solvePnP(obj, true_px, K.K, K.dist_coeffs)
        est_px = cv2.projectPoints(obj, r2, t2, K.K, K.dist_coeffs)[0]
        d.append(np.linalg.norm((true_px - est_px).reshape(-1, 2), axis=1))
    d = np.concatenate(d)
    assert np.median(d) < 0.2 and d.max() < 0.6, (np.median(d), d.max())


def test_stereo_extrinsics_recovered(boards):
    pairs, T_lr, _, _ = boards
    T, rms = stereo_extrinsics(pairs, LEFT, RIGHT, SPEC)
    p, a = pose_error(T, T_lr)
    assert p < 0.001 and a < 0.1 and rms < 0.6, (p, a, rms)


def test_stereo_from_ring_poses_and_bad_input(boards):
    pairs, T_lr, _, _ = boards
    T_cl = np.eye(4)
    T_cl[:3, :3], T_cl[:3, 3] = _rot([0.3, -0.2, 0.1]), [0.01, 0.02, 0.5]
    poses = {"l": T_cl, "r": np.linalg.inv(T_lr) @ T_cl}  # T_cam_turntable of each eye
    np.testing.assert_allclose(stereo_from_ring(poses, "l", "r"), T_lr, atol=1e-12)
    blank = np.full_like(pairs[0][0], 128)
    with pytest.raises(CalibrationError, match="found in 2 of 6 images"):
        calibrate_intrinsics([pairs[0][0], pairs[1][0]] + [blank] * 4, SPEC)
    assert calibrate_intrinsics([p[0] for p in pairs[:4]] + [blank], SPEC).views_skipped == [4]
    with pytest.raises(CalibrationError, match="image 1 is 320×360"):
        calibrate_intrinsics([pairs[0][0], pairs[0][0][:, :320]], SPEC)
    with pytest.raises(CalibrationError, match="bad ChArUco board"):
        CharucoSpec(marker=0.05).board()
