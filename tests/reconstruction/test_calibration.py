"""Turntable-ring calibration and the plant frame, on a short simulated scan (6 stops)."""

import dataclasses

import numpy as np
import pytest

from reconstruction.calibration import (
    CalibrationError,
    TooFewDetections,
    calibrate_scan,
    estimate_plant_frame,
    pose_error,
    ring_board,
)
from reconstruction.marker_layout import TURNTABLE_RING
from sim.bench.calibration import capture_scan, pot_marker_geometry
from sim.station import build_sim_station
from station.station_file import load_station_file

STOPS = 6


@pytest.fixture(scope="module")
def scan():
    st = build_sim_station(load_station_file().data, plant_name="pepper-1", with_arm=False)
    with st:
        frames, angles, intrinsics, truth = capture_scan(st, STOPS)
    return st, frames, angles, intrinsics, truth


def _blank(frame):
    return dataclasses.replace(frame, image=np.full_like(frame.image, 128))


def _errors(calib, truth, keys=None):
    pos, rot = [], []
    for key in keys or truth:
        p, a = pose_error(calib.T_plant_cam(*key), truth[key])
        pos.append(1000 * p)
        rot.append(a)
    return np.array(pos), np.array(rot)


def test_board_object_points_are_the_ring():
    board = ring_board(TURNTABLE_RING)
    assert list(board.getIds().ravel()) == list(TURNTABLE_RING.ids)
    np.testing.assert_allclose(board.getObjPoints()[3], TURNTABLE_RING.corners_turntable(3),
                               atol=1e-6)


def test_poses_match_truth(scan):
    st, frames, angles, intrinsics, truth = scan
    calib = calibrate_scan(frames, angles, intrinsics)
    r, h = pot_marker_geometry(st.world.plant)
    plant = estimate_plant_frame(calib, pot_radius_at_marker=r, marker_height=h)
    assert calib.views_total == 4 * STOPS and calib.views_kept == 4 * STOPS
    assert all(v < 1.5 for v in calib.rms_px.values())
    pos, rot = _errors(calib, truth)
    # 6 stops show the pot tag in only a few views, so the plant's yaw (shared by every view)
    # is looser than the 24-stop bench's targets (≤ 1 mm, ≤ 0.1° median)
    assert np.median(pos) <= 3.0 and np.median(rot) <= 0.4, (pos, rot)
    assert pos.max() <= 5.0 and rot.max() <= 0.6, (pos, rot)
    # the camera poses alone (turntable frame) are much tighter
    T_tp = st.world.T_turntable_plant
    cam = [pose_error(calib.T_turntable_cam_at_stop(e, k), T_tp @ T) for (e, k), T in truth.items()]
    assert np.median([1000 * p for p, _ in cam]) <= 1.5 and max(a for _, a in cam) <= 0.3
    p, a = pose_error(plant.T_turntable_plant, st.world.T_turntable_plant)
    assert p < 0.003 and a < 1.0
    # the eye model: pose at any angle is the zero pose turned by the plate
    e = calib.eyes[0]
    np.testing.assert_allclose(
        calib.T_cam_turntable(e, 0.3) @ np.linalg.inv(calib.T_cam_turntable(e, 0.1)),
        calib.T_cam_turntable(e, 0.3) @ np.linalg.inv(calib.T_cam_turntable0[e] @ _rz(0.1)),
    )


def _rz(a):
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


def test_missing_detections_are_derived_not_dropped(scan):
    st, frames, angles, intrinsics, truth = scan
    eye = "zed-upper/left"
    hidden = {1, 4}
    frames2 = {k: [(_blank(f) if (k in hidden and f.camera == eye) else f) for f in fs]
               for k, fs in frames.items()}
    calib = calibrate_scan(frames2, angles, intrinsics)
    r, h = pot_marker_geometry(st.world.plant)
    estimate_plant_frame(calib, pot_radius_at_marker=r, marker_height=h)
    assert calib.views_kept == 4 * STOPS
    assert calib.views_paper_rule == 4 * STOPS - len(hidden)
    for k in hidden:
        assert calib.derived(eye, k) and np.isnan(calib.rms_px_view[(eye, k)])
    assert calib.detected(eye, 0)
    pos, rot = _errors(calib, truth, [(eye, k) for k in hidden])
    assert pos.max() <= 5.0 and rot.max() <= 0.6, (pos, rot)


def test_an_eye_that_sees_nothing_is_an_error_naming_it(scan):
    _, frames, angles, intrinsics, _ = scan
    eye = "zed-lower/right"
    frames2 = {k: [(_blank(f) if f.camera == eye else f) for f in fs] for k, fs in frames.items()}
    with pytest.raises(TooFewDetections, match="zed-lower/right.*0 marker detection"):
        calibrate_scan(frames2, angles, intrinsics)


def test_bad_inputs_are_clear_errors(scan):
    _, frames, angles, intrinsics, _ = scan
    with pytest.raises(CalibrationError, match="no intrinsics for eye"):
        calibrate_scan(frames, angles, {k: v for k, v in intrinsics.items() if "upper" in k})
    with pytest.raises(CalibrationError, match="no angle"):
        calibrate_scan(frames, {0: 0.0}, intrinsics)
    calib = calibrate_scan({0: frames[0]}, {0: angles[0]}, intrinsics)
    with pytest.raises(CalibrationError, match="estimate_plant_frame"):
        calib.T_plant_cam(calib.eyes[0], 0)
