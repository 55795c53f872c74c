"""The scan procedure captures every stop × eye once, writes as it goes, and resumes."""

import pytest

from drivers.interfaces import DeviceTimeout
from station.scan import load_view_image, read_index, scan
from station.station_file import open_station


@pytest.fixture()
def station():
    with open_station(plant="croton", with_arm=False) as st:
        yield st


@pytest.fixture()
def small(tmp_path):
    """The simulated station at a quarter of its camera resolution: the same logic, faster."""
    from test_run import small_station

    cfg = tmp_path / "cfg"
    cfg.mkdir()
    with open_station(small_station(cfg), plant="croton", with_arm=False) as st:
        yield st


def test_scan_captures_every_stop_and_eye(station, tmp_path):
    views = scan(station.scan_turntable, station.stereo_cameras, tmp_path, stops=3, progress=False)
    assert len(views) == 12
    assert {(v.stop, v.eye) for v in views} == {(k, e) for k in range(3)
                                              for c in station.stereo_cameras for e in c.eyes}
    v = views[5]
    assert load_view_image(tmp_path, v).shape == (v.height, v.width, 3)
    assert abs(v.angle_encoder - v.angle_commanded) < 1e-3


def test_a_fault_mid_stop_commits_none_of_it_and_resume_skips_finished_stops(small, tmp_path):
    cam = small.stereo_cameras[1]
    scan(small.scan_turntable, small.stereo_cameras, tmp_path, stops=1, progress=False)
    # a test may arm the simulated device's fault plan; the scan only sees the typed error
    cam.faults.inject(cam.name, "timeout", "capture", count=1)
    with pytest.raises(DeviceTimeout):
        scan(small.scan_turntable, small.stereo_cameras, tmp_path, stops=4, progress=False)
    saved = read_index(tmp_path)
    # stop 0 was committed; stop 1's first camera was taken, but a stop is one plate pose and
    # its views are committed together: without the second camera nothing of stop 1 counts
    assert {v.stop for v in saved} == {0} and len(saved) == 4
    before = {v.file: v.sha256 for v in saved}
    views = scan(small.scan_turntable, small.stereo_cameras, tmp_path, stops=4,
                 progress=False)
    assert len(views) == 16 and len({(v.stop, v.eye) for v in views}) == 16
    index = read_index(tmp_path)
    assert len(index) == 16 and len(read_index(tmp_path, all_entries=True)) == 16
    assert all({v.file: v.sha256 for v in index}[f] == h for f, h in before.items())
    assert len({v.angle_encoder for v in index if v.stop == 1}) == 1  # one plate pose


def test_a_stop_whose_image_went_missing_is_taken_again_whole_and_the_stale_entry_is_gone(
        small, tmp_path):
    """Review note: on resume a deleted image was re-captured but its stale index entry stayed
    and scan() returned both; now the stop is superseded whole and each (stop, eye) is once."""
    first = scan(small.scan_turntable, small.stereo_cameras, tmp_path, stops=2,
                 progress=False)
    lost = next(v for v in first if v.stop == 1)
    (tmp_path / lost.file).unlink()
    kept = {v.file: (tmp_path / v.file).read_bytes() for v in first if v.stop == 1
            and v.file != lost.file}
    views = scan(small.scan_turntable, small.stereo_cameras, tmp_path, stops=2,
                 progress=False)
    assert len(views) == 8 and len({(v.stop, v.eye) for v in views}) == 8
    assert len(read_index(tmp_path, all_entries=True)) == 12  # stop 1 appended again whole
    again = [v for v in views if v.stop == 1]
    assert all((tmp_path / v.file).exists() for v in again)
    assert len({v.commit for v in again}) == 1
    # the committed images of the old stop 1 were not overwritten: the new ones have new names
    assert all((tmp_path / f).read_bytes() == b for f, b in kept.items())
    assert all(v.file not in kept for v in again)
    assert [v for v in views if v.stop == 0] == [v for v in first if v.stop == 0]


def test_a_commit_torn_by_a_kill_does_not_count(small, tmp_path):
    scan(small.scan_turntable, small.stereo_cameras, tmp_path, stops=2, progress=False)
    lines = (tmp_path / "frames.jsonl").read_text().splitlines()
    (tmp_path / "frames.jsonl").write_text("\n".join(lines[:6]) + "\n" + lines[6][:20])
    assert {v.stop for v in read_index(tmp_path)} == {0}
    views = scan(small.scan_turntable, small.stereo_cameras, tmp_path, stops=2,
                 progress=False)
    assert len(views) == 8


def test_corrupt_image_is_detected(station, tmp_path):
    views = scan(station.scan_turntable, station.stereo_cameras[:1], tmp_path, stops=1,
                 progress=False)
    (tmp_path / views[0].file).write_bytes(b"not a png")
    with pytest.raises(ValueError, match="do not match the hash"):
        load_view_image(tmp_path, views[0])
