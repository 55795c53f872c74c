"""Plant registration at the inspection site: the pot tags and the plate's ring, seen by the
inspection camera over a few plate angles, place the plant in the camera and the robot base."""

import json

import numpy as np
import pytest

from drivers.interfaces import Frame
from reconstruction.calibration import pose_error
from reconstruction.registration import (
    RegistrationError,
    capture_registration_views,
    register_at_inspection,
    register_plant,
)
from station.station_file import load_station_file

ANGLES = tuple(np.radians([0.0, 120.0, 240.0]))


@pytest.fixture(scope="module")
def station():
    from sim.station import build_sim_station
    from sim.world import rot_z

    st = build_sim_station(load_station_file().data, plant_name="pepper-1", seed=2)
    T = rot_z(np.radians(-40.0))
    T[:2, 3] = [-0.006, 0.004]
    st.world.move_plant("inspection", T)
    with st:
        yield st


def _truth(st):
    T_base_world = np.linalg.inv(st.arm.T_world_base)
    T_base_cam = T_base_world @ st.inspection_camera.camera.T_world_cam
    return T_base_cam, T_base_world @ st.world.T_world_plant()


def test_plant_in_the_robot_base_from_three_angles(station, tmp_path):
    T_base_cam, _ = _truth(station)
    reg = register_at_inspection(station.inspection_turntable, station.inspection_camera,
                                 T_base_cam=T_base_cam, angles=ANGLES)
    assert reg.calibration.plant.tag_ids_seen == [20, 21, 22, 23]
    _, T_true = _truth(station)  # the plate is back at the first angle
    enc = station.inspection_turntable.status().angle
    p, a = pose_error(reg.T_base_plant(enc + reg.stop_correction[0]), T_true)
    assert p < 2e-3 and a < 0.5  # the realism figure: 2 mm / 0.5°
    # the plate's axis in the base frame is the turntable's, at its known position
    T_bt = reg.T_base_turntable(0.0)
    axis_true = (np.linalg.inv(station.arm.T_world_base)[:3, :3] @ [0, 0, 1.0])
    assert np.degrees(np.arccos(np.clip(T_bt[:3, 2] @ axis_true, -1, 1))) < 0.5
    s = json.loads(reg.write(tmp_path / "registration.json").read_text())
    assert "T_base_cam" in s and s["plant_fit"]["tag_ids_seen"] == [20, 21, 22, 23]


def test_without_hand_eye_only_the_camera_frame_is_known(station):
    frames, enc = capture_registration_views(station.inspection_turntable,
                                             station.inspection_camera, ANGLES)
    reg = register_plant(frames, enc)
    assert reg.T_cam_plant(enc[0]).shape == (4, 4)
    with pytest.raises(RegistrationError, match="no hand-eye calibration"):
        reg.T_base_plant(0.0)


def test_bad_input_is_refused_with_the_reason(station):
    with pytest.raises(RegistrationError, match="no inspection frames"):
        register_plant({}, {})
    K = station.inspection_camera.intrinsics
    blank = {k: Frame(np.full((K.height, K.width, 3), 128, np.uint8), 0.0, "brio", K, 0.01)
             for k in range(2)}
    with pytest.raises(RegistrationError, match="brio"):
        register_plant(blank, {0: 0.0, 1: 1.0})
    with pytest.raises(RegistrationError, match="no plate angle"):
        register_plant(blank, {0: 0.0})
    with pytest.raises(RegistrationError, match="rigid"):
        register_plant(blank, {0: 0.0, 1: 1.0}, T_base_cam=np.ones((4, 4)))
