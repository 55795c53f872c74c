"""The scan procedure captures every stop × eye once, writes as it goes, and resumes."""

import pytest

from drivers.interfaces import DeviceTimeout
from station.scan import load_view_image, read_index, scan
from station.station_file import open_station


@pytest.fixture()
def station():
    with open_station(plant="croton", with_arm=False) as st:
        yield st


def test_scan_captures_every_stop_and_eye(station, tmp_path):
    views = scan(station.scan_turntable, station.stereo_cameras, tmp_path, stops=3, progress=False)
    assert len(views) == 12
    assert {(v.stop, v.eye) for v in views} == {(k, e) for k in range(3)
                                              for c in station.stereo_cameras for e in c.eyes}
    v = views[5]
    assert load_view_image(tmp_path, v).shape == (v.height, v.width, 3)
    assert abs(v.angle_encoder - v.angle_commanded) < 1e-3


def test_a_fault_mid_scan_loses_nothing_and_resume_skips_finished_stops(station, tmp_path):
    cam = station.stereo_cameras[1]
    # a test may arm the simulated device's fault plan; the scan only sees the typed error
    cam.faults.inject(cam.name, "timeout", "capture", count=1)
    with pytest.raises(DeviceTimeout):
        scan(station.scan_turntable, station.stereo_cameras, tmp_path, stops=4, progress=False)
    saved = read_index(tmp_path)
    assert len(saved) == 2  # stop 0 of the first camera was written before the fault
    before = {v.file: v.sha256 for v in saved}
    views = scan(station.scan_turntable, station.stereo_cameras, tmp_path, stops=4,
                 progress=False)
    assert len(views) == 16 and len({(v.stop, v.eye) for v in views}) == 16
    index = read_index(tmp_path)
    assert len(index) == 16  # nothing captured twice
    assert all({v.file: v.sha256 for v in index}[f] == h for f, h in before.items())


def test_corrupt_image_is_detected(station, tmp_path):
    views = scan(station.scan_turntable, station.stereo_cameras[:1], tmp_path, stops=1,
                 progress=False)
    (tmp_path / views[0].file).write_bytes(b"not a png")
    with pytest.raises(ValueError, match="do not match the hash"):
        load_view_image(tmp_path, views[0])
