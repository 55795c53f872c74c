"""The simulated devices behave like hardware where the controller can tell."""

import copy

import numpy as np
import pytest

from drivers.interfaces import DeviceFault, DeviceTimeout, NotConnected, SafetyViolation
from sim.station import build_sim_station
from sim.twins import trapezoid_duration
from sim.world import SimConfigError
from station.station_file import load_station_file


@pytest.fixture(scope="module")
def cfg():
    return load_station_file().data


@pytest.fixture()
def station(cfg):
    with build_sim_station(cfg, plant_name="croton", with_arm=False) as st:
        yield st


def test_trapezoid_profile():
    assert trapezoid_duration(0.0, 1.0, 2.0) == 0.0
    # triangular: never reaches top speed
    assert trapezoid_duration(0.1, 1.0, 2.0) == pytest.approx(2 * np.sqrt(0.1 / 2.0))
    # trapezoidal: cruise + ramps
    assert trapezoid_duration(np.pi, 1.0, 2.0) == pytest.approx(np.pi + 0.5)


def test_turntable_lands_within_repeatability_and_reports_commanded(station):
    tt, world = station.scan_turntable, station.world
    errors = []
    for k in range(24):
        target = np.deg2rad(15 * k)
        reported = tt.rotate_to(target)
        assert reported == pytest.approx(target % (2 * np.pi), abs=np.deg2rad(0.015))
        true = world.sites["scan"].angle
        errors.append(np.rad2deg((true - target + np.pi) % (2 * np.pi) - np.pi))
    errors = np.abs(errors)
    assert errors.max() <= 0.1 + 1e-9
    assert errors.max() > 0.005  # the noise is real, not zero


def test_turntable_motion_takes_simulated_time(station):
    tt, clock = station.scan_turntable, station.world.clock
    t0 = clock.now()
    tt.rotate_by(np.deg2rad(15))
    assert clock.now() - t0 == pytest.approx(
        trapezoid_duration(np.deg2rad(15), tt.max_speed, tt.max_accel) + tt.settle_time, rel=1e-6
    )


def test_interlock_refuses_motion_before_it_leaves_the_driver(station):
    tt = station.scan_turntable
    before = (tt.status().angle, station.world.sites["scan"].angle)
    tt.add_interlock(lambda: "tool within 5 cm of the plant")
    with pytest.raises(SafetyViolation, match="tool within 5 cm"):
        tt.rotate_by(0.3)
    assert (tt.status().angle, station.world.sites["scan"].angle) == before
    tt.clear_interlocks()
    tt.rotate_by(0.3)


def test_estop_stops_and_refuses_until_reset(station):
    tt = station.scan_turntable
    tt.stop()
    with pytest.raises(SafetyViolation, match="e-stopped"):
        tt.rotate_by(0.1)
    tt.reset()
    tt.rotate_by(0.1)


def test_injected_faults_are_typed_and_one_shot(station):
    cam = station.stereo_cameras[0]
    station.faults.inject(cam.name, "timeout", "capture")
    with pytest.raises(DeviceTimeout, match=cam.name):
        cam.capture()
    station.faults.inject(station.scan_turntable.name, "garbage")
    with pytest.raises(DeviceFault, match="unparseable"):
        station.scan_turntable.rotate_by(0.1)
    left, right = cam.capture()  # the next command works again
    assert left.image.shape == (360, 640, 3) and right.timestamp == left.timestamp


def test_commands_before_connect_are_refused(cfg):
    st = build_sim_station(cfg, plant_name="croton", with_arm=False)
    with pytest.raises(NotConnected):
        st.scan_turntable.rotate_by(0.1)
    with pytest.raises(NotConnected):
        st.inspection_camera.capture()


def test_stereo_pair_is_vertical_with_the_zed_baseline(station):
    for cam in station.stereo_cameras:
        T = cam.T_left_right
        assert np.linalg.norm(T[:3, 3]) == pytest.approx(0.120, abs=1e-9)
        right_minus_left = cam.right.camera.T_world_cam[:3, 3] - cam.left.camera.T_world_cam[:3, 3]
        optical_axis = cam.left.camera.T_world_cam[:3, 2]
        horizontal_side = np.cross(optical_axis, [0.0, 0.0, 1.0])
        # stood on its side: the baseline lies in the vertical plane of the view, pointing up
        assert abs(right_minus_left @ horizontal_side) < 1e-9
        assert right_minus_left[2] > 0.08


def test_four_eyes_at_four_elevations(station):
    heights = sorted(e.camera.T_world_cam[2, 3] for e in station.scan_eyes())
    assert len(heights) == 4 and np.all(np.diff(heights) > 0.05)


def test_capture_sees_the_plant(station):
    left, _ = station.stereo_cameras[0].capture()
    truth = station.world.last_truth[station.stereo_cameras[0].left.name]
    plant = (truth.ids >= 1) & (truth.ids <= 999)
    assert 0.02 < plant.mean() < 0.7  # croton, small in the lower-left eye; pot tags hide some
    assert left.image.dtype == np.uint8


@pytest.mark.parametrize(
    "mutate, message",
    [
        (
            lambda c: c["scan"]["stereo_cameras"][0]["mount"].update(look_at=[0.0, -2.0, 0.17]),
            "looks away",
        ),
        (lambda c: c["scan"]["stereo_cameras"][0].update(resolution=[-640, 360]), "positive"),
        (
            lambda c: c["scan"]["stereo_cameras"][0]["mount"].update(
                left_eye=[0.0, 0.0, 0.17], look_at=[0.0, 0.0, 0.17]
            ),
            "look_at equals",
        ),
        (lambda c: c["scan"]["stereo_cameras"][0].pop("baseline"), "baseline"),
    ],
)
def test_bad_station_descriptions_get_clear_errors(cfg, mutate, message):
    bad = copy.deepcopy(cfg)
    mutate(bad)
    with pytest.raises(SimConfigError, match=message):
        build_sim_station(bad, plant_name="croton", with_arm=False)


def test_unknown_plant_is_refused(cfg):
    with pytest.raises(ValueError, match="no-such-plant"):
        build_sim_station(cfg, plant_name="no-such-plant", with_arm=False)
