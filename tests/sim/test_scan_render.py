"""A simulated scan: posed views, true masks, nerfstudio layout, markers a detector can find."""

import json

import numpy as np
import pytest

from sim.scan_render import OPENCV_TO_OPENGL, render_scan, write_scan
from sim.station import build_sim_station
from station.cli import main
from station.station_file import load_station_file


@pytest.fixture(scope="module")
def scan_and_station():
    st = build_sim_station(load_station_file().data, plant_name="pepper-1", with_arm=False)
    with st:
        scan = render_scan(st, stops=4, progress=False)
    return scan, st


def test_views_and_truth(scan_and_station):
    scan, _ = scan_and_station
    assert len(scan.views) == 16
    for v in scan.views:
        R = v.T_plant_cam[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert 0.01 < v.mask.mean() < 0.6
        # the camera looks at the plant: the plant origin is in front of it
        assert (np.linalg.inv(v.T_plant_cam) @ [0, 0, 0.15, 1])[2] > 0.2


def test_visible_turntable_markers_are_found(scan_and_station):
    scan, _ = scan_and_station
    found, visible = scan.marker_stats
    assert visible >= 40
    assert found / visible >= 0.9  # the bench measures the full scan against ≥ 95 %


def test_written_dataset_is_nerfstudio_layout(scan_and_station, tmp_path):
    scan, st = scan_and_station
    sheet = write_scan(scan, st, tmp_path)
    doc = json.loads((tmp_path / "transforms.json").read_text())
    assert doc["camera_model"] == "OPENCV" and len(doc["frames"]) == 16
    f = doc["frames"][5]
    assert (tmp_path / f["file_path"]).exists() and (tmp_path / f["mask_path"]).exists()
    c2w = np.array(f["transform_matrix"]) @ OPENCV_TO_OPENGL
    np.testing.assert_allclose(c2w, scan.views[5].T_plant_cam, atol=1e-9)
    assert sheet.exists() and sheet.stat().st_size > 10_000


def test_cli_sim_plants_lists_the_presets(capsys):
    assert main(["sim", "plants"]) == 0
    out = capsys.readouterr().out
    for name, n in [("pepper-1", 23), ("pepper-2", 17), ("pepper-3", 22), ("pp-philodendron", 7),
                    ("alocasia", 6), ("anthurium", 12), ("chroma-belize", 13), ("croton", 9)]:
        line = next(ln for ln in out.splitlines() if ln.startswith(name + " "))
        assert f" {n} " in line


def test_cli_render_refuses_bad_input(tmp_path, capsys):
    assert main(["sim", "render", "--plant", "tomato", "--out", str(tmp_path)]) == 2
    assert "unknown plant preset 'tomato'" in capsys.readouterr().err
    assert main(["sim", "render", "--plant", "croton", "--stops", "0", "--out", str(tmp_path)]) == 2
    assert "at least one stop" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nscan: {}\n")
    assert main(["sim", "render", "--station", str(bad), "--out", str(tmp_path)]) == 2
    assert "bad.yaml" in capsys.readouterr().err
