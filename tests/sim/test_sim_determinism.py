"""A restarted station process sees the same simulated world: noise follows the state, not the
number of earlier commands (what makes a killed-and-resumed run comparable to an unbroken one)."""

import numpy as np

from sim.station import build_sim_station
from station.station_file import load_station_file


def _station():
    return build_sim_station(load_station_file().data, plant_name="pepper-1", seed=3,
                             with_arm=False)


def test_same_stop_same_plate_and_image_whatever_came_before():
    a, b = _station(), _station()
    with a, b:
        a.scan_turntable.rotate_to(np.pi / 2)
        img_a = a.stereo_cameras[0].capture()[0].image
        for k in range(3):  # b takes another way to the same stop, capturing on the way
            b.scan_turntable.rotate_to(k * 0.4)
            b.stereo_cameras[0].capture()
        b.scan_turntable.rotate_to(np.pi / 2)
        img_b = b.stereo_cameras[0].capture()[0].image
        angle_a = a.world.sites[a.scan_turntable.site].angle
        angle_b = b.world.sites[b.scan_turntable.site].angle
    assert angle_a == angle_b
    np.testing.assert_array_equal(img_a, img_b)


def test_noise_still_differs_between_stops_and_eyes():
    st = _station()
    with st:
        errs = []
        for k in range(6):
            cmd = st.scan_turntable.rotate_to(k * np.pi / 3)
            errs.append(st.world.sites[st.scan_turntable.site].angle - cmd)
        left, right = st.stereo_cameras[0].capture()
    assert len({round(e, 9) for e in errs}) == 6
    assert not np.array_equal(left.image, right.image)
