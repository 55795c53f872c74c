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
from reconstruction.marker_layout import POT_TAGS, TURNTABLE_RING
from sim.bench.calibration import capture_scan, stereo_pairs
from sim.station import build_sim_station
from station.station_file import load_station_file

STOPS = 6


@pytest.fixture(scope="module")
def scan():
    st = build_sim_station(load_station_file().data, plant_name="pepper-1", with_arm=False)
    with st:
        frames, angles, intrinsics, truth = capture_scan(st, STOPS)
        pairs = stereo_pairs(st)
    return st, frames, angles, intrinsics, truth, pairs


def _tag_geometry(plant):
    """(distance from the pot axis, height) of the sim pot tags: what a recipe would store."""
    T = plant.marker.by_id(POT_TAGS.first_id).T_parent_marker
    return float(np.hypot(T[0, 3], T[1, 3])), float(T[2, 3])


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
    st, frames, angles, intrinsics, truth, pairs = scan
    calib = calibrate_scan(frames, angles, intrinsics, stereo_pairs=pairs)
    plant = estimate_plant_frame(calib)  # tag distance and height fitted
    assert calib.views_total == 4 * STOPS and calib.views_kept == 4 * STOPS
    assert calib.stereo_pairs == {"zed-lower/right": "zed-lower/left",
                                  "zed-upper/right": "zed-upper/left"}
    assert all(v < 1.0 for v in calib.rms_px.values())
    pos, rot = _errors(calib, truth)
    # 6 stops give fewer detections than the 24-stop bench (targets ≤ 1 mm, ≤ 0.1° median)
    assert np.median(pos) <= 1.5 and np.median(rot) <= 0.15, (pos, rot)
    assert pos.max() <= 3.0 and rot.max() <= 0.3, (pos, rot)
    T_tp = st.world.T_turntable_plant
    p, a = pose_error(plant.T_turntable_plant, T_tp)
    assert p < 0.001 and a < 0.1, (p, a)
    assert len(plant.tag_ids_seen) >= 3 and plant.detections_rejected <= 2
    d, h = _tag_geometry(st.world.plant)
    assert abs(plant.tag_distance - d) < 0.001 and abs(plant.tag_height - h) < 0.001
    assert "tag_distance" in plant.fitted and "tag_height" in plant.fitted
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


def test_the_stereo_tie_beats_free_eyes(scan):
    st, frames, angles, intrinsics, truth, pairs = scan
    T_tp = st.world.T_turntable_plant
    worst = []
    for sp in (None, pairs):
        calib = calibrate_scan(frames, angles, intrinsics, stereo_pairs=sp)
        worst.append(max(pose_error(calib.T_turntable_cam_at_stop(e, k), T_tp @ T)[1]
                         for (e, k), T in truth.items()))
    assert worst[1] < worst[0], worst


def test_recipe_geometry_and_too_few_tags(scan):
    st, frames, angles, intrinsics, truth, pairs = scan
    calib = calibrate_scan(frames, angles, intrinsics, stereo_pairs=pairs)
    d, h = _tag_geometry(st.world.plant)
    plant = estimate_plant_frame(calib, tag_distance=d, tag_height=h)
    assert plant.fitted[:3] == ["x", "y", "yaw"] and "tag_distance" not in plant.fitted
    p, a = pose_error(plant.T_turntable_plant, st.world.T_turntable_plant)
    assert p < 0.001 and a < 0.1, (p, a)
    # one tag only: its distance from the pot axis cannot be fitted
    one = dataclasses.replace(POT_TAGS, count=1)
    with pytest.raises(CalibrationError, match="only pot tag 20 was seen.*tag_distance"):
        estimate_plant_frame(calib, tags=one)
    with pytest.raises(CalibrationError, match="tag_distance must be"):
        estimate_plant_frame(calib, tag_distance=-1.0)


def test_missing_detections_are_derived_not_dropped(scan):
    st, frames, angles, intrinsics, truth, pairs = scan
    eye = "zed-upper/left"
    hidden = {1, 4}
    frames2 = {k: [(_blank(f) if (k in hidden and f.camera == eye) else f) for f in fs]
               for k, fs in frames.items()}
    calib = calibrate_scan(frames2, angles, intrinsics)
    estimate_plant_frame(calib)
    assert calib.views_kept == 4 * STOPS
    assert calib.views_paper_rule == 4 * STOPS - len(hidden)
    for k in hidden:
        assert calib.derived(eye, k) and np.isnan(calib.rms_px_view[(eye, k)])
    assert calib.detected(eye, 0)
    pos, rot = _errors(calib, truth, [(eye, k) for k in hidden])
    assert pos.max() <= 5.0 and rot.max() <= 0.6, (pos, rot)


def test_an_eye_that_sees_nothing_is_an_error_naming_it(scan):
    _, frames, angles, intrinsics, truth, pairs = scan
    eye = "zed-lower/right"
    frames2 = {k: [(_blank(f) if f.camera == eye else f) for f in fs] for k, fs in frames.items()}
    with pytest.raises(TooFewDetections, match="zed-lower/right.*0 marker detection"):
        calibrate_scan(frames2, angles, intrinsics)
    # ... unless its stereo partner saw the ring: then its pose comes through the pair
    calib = calibrate_scan(frames2, angles, intrinsics, stereo_pairs=pairs)
    assert all(calib.derived(eye, k) for k in calib.stops)
    T_ct = calib.T_cam_turntable0  # the right eye is the left one moved by the baseline
    np.testing.assert_allclose(T_ct["zed-lower/left"] @ np.linalg.inv(T_ct[eye]), pairs[0][2],
                               atol=1e-9)
    lost = "zed-lower/left"
    frames3 = {k: [(_blank(f) if "zed-lower" in f.camera else f) for f in fs]
               for k, fs in frames.items()}
    with pytest.raises(TooFewDetections, match=f"{lost}.*stereo partner"):
        calibrate_scan(frames3, angles, intrinsics, stereo_pairs=pairs)


def test_bad_inputs_are_clear_errors(scan):
    _, frames, angles, intrinsics, _, pairs = scan
    with pytest.raises(CalibrationError, match="is not rigid"):
        calibrate_scan(frames, angles, intrinsics,
                       stereo_pairs=[(pairs[0][0], pairs[0][1], 2 * np.eye(4))])
    with pytest.raises(CalibrationError, match="corner_refinement"):
        calibrate_scan(frames, angles, intrinsics, corner_refinement="BEST")
    with pytest.raises(CalibrationError, match="no intrinsics for eye"):
        calibrate_scan(frames, angles, {k: v for k, v in intrinsics.items() if "upper" in k})
    with pytest.raises(CalibrationError, match="no angle"):
        calibrate_scan(frames, {0: 0.0}, intrinsics)
    calib = calibrate_scan({0: frames[0]}, {0: angles[0]}, intrinsics)
    with pytest.raises(CalibrationError, match="estimate_plant_frame"):
        calib.T_plant_cam(calib.eyes[0], 0)
