"""`botanybot calibrate` and reconstruction.capture on a short simulated scan (4 stops)."""

import json
import shutil

import numpy as np
import pytest

from reconstruction.calibration import calibrate_scan_dir, pose_error
from reconstruction.capture import (
    CALIBRATION_FILE,
    CameraModel,
    camera_model_from_devices,
    read_camera_model,
    write_camera_model,
)
from reconstruction.dataset import dataset_from_scan, nerfstudio_to_opencv, validate_dataset
from sim.station import build_sim_station
from station.cli import main
from station.scan import scan
from station.station_file import load_station_file

STOPS = 4
PLANT = "pepper-1"


class _TrueAngle:
    """The sim turntable, noting where the plate truly landed at each stop (test-only truth)."""

    def __init__(self, station):
        self.st, self.landed = station, []

    def rotate_to(self, angle, timeout=30.0):
        enc = self.st.scan_turntable.rotate_to(angle, timeout=timeout)
        self.landed.append(self.st.world.sites["scan"].angle)
        return enc


@pytest.fixture(scope="module")
def scanned(tmp_path_factory):
    d = tmp_path_factory.mktemp("scan")
    st = build_sim_station(load_station_file().data, plant_name=PLANT, with_arm=False)
    tt = _TrueAngle(st)
    with st:
        scan(tt, st.stereo_cameras, d, stops=STOPS, progress=False)
        T_wt0 = st.world.T_world_turntable("scan") @ _rz(-st.world.sites["scan"].angle)
        truth = {}
        for k, a in enumerate(tt.landed):
            T_world_plant = T_wt0 @ _rz(a) @ st.world.T_turntable_plant
            for eye in st.scan_eyes():
                truth[(eye.name, k)] = np.linalg.inv(T_world_plant) @ eye.camera.T_world_cam
        model = camera_model_from_devices(st.stereo_cameras)
    return d, truth, model


def _rz(a):
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


def test_calibrate_writes_a_posed_masked_dataset_and_keeps_it(scanned, tmp_path, capsys):
    scan_dir, truth, _ = scanned
    out = tmp_path / "capture"
    assert main(["calibrate", str(scan_dir), "--out", str(out)]) == 0
    assert f"{4 * STOPS} views in {out}" in capsys.readouterr().out
    assert validate_dataset(out) == []
    assert (scan_dir / "cameras.json").is_file()  # the camera model kept beside the scan
    doc = json.loads((out / "transforms.json").read_text())
    assert len(doc["frames"]) == 4 * STOPS and all("mask_path" in f for f in doc["frames"])
    pos, rot = [], []
    for f in doc["frames"]:
        p, a = pose_error(nerfstudio_to_opencv(f["transform_matrix"]), truth[(f["eye"], f["stop"])])
        pos.append(1000 * p)
        rot.append(a)
    assert np.median(pos) < 2.0 and np.median(rot) < 0.2, (pos, rot)
    assert max(pos) < 4.0 and max(rot) < 0.4, (pos, rot)
    calib = json.loads((out / CALIBRATION_FILE).read_text())
    assert len(calib["views"]) == 4 * STOPS and calib["plant"]["tag_ids_seen"]
    v = calib["views"][0]
    assert {"T_turntable_cam", "derived", "rms_px", "eye", "stop"} <= set(v)
    assert set(calib["eyes"]["zed-upper/left"]) >= {"T_cam_turntable0", "axis_direction_cam",
                                                     "rms_px", "tied_to"}
    assert calib["eyes"]["zed-upper/right"]["tied_to"] == "zed-upper/left"
    # run again: the finished dataset is adopted, not rewritten
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    assert main(["calibrate", str(scan_dir), "--out", str(out)]) == 0
    assert before == {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    # checked against a calibration folder that is not there: a clear error
    assert main(["calibrate", str(scan_dir), "--out", str(tmp_path / "c2"),
                 "--check-against", str(tmp_path / "nope")]) == 2
    assert "no calibration there" in capsys.readouterr().err


def test_refuses_a_folder_with_other_things_and_a_non_scan(scanned, tmp_path, capsys):
    scan_dir, _, _ = scanned
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    assert main(["calibrate", str(scan_dir), "--out", str(tmp_path / "busy")]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (tmp_path / "busy" / "notes.txt").read_text() == "mine"
    assert main(["calibrate", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "not a scan folder" in capsys.readouterr().err


def test_camera_model_round_trip_and_no_silent_replacement(scanned, tmp_path):
    _, _, model = scanned
    write_camera_model(tmp_path, model)
    back = read_camera_model(tmp_path)
    assert back.to_json() == model.to_json()
    write_camera_model(tmp_path, model)  # the same model again: fine
    other = CameraModel(dict(model.intrinsics), [(a, b, 2 * T - np.eye(4) * 0)
                                                 for a, b, T in model.stereo_pairs])
    with pytest.raises(FileExistsError, match="different camera model"):
        write_camera_model(tmp_path, other)
    with pytest.raises(FileNotFoundError, match="no camera model"):
        read_camera_model(tmp_path / "nowhere")


def test_the_runs_stage_entry_points(scanned, tmp_path):
    """What station/stages_pipeline attaches: calibrate_scan_dir, then dataset_from_scan."""
    scan_dir, _, model = scanned
    views = tmp_path / "views"
    shutil.copytree(scan_dir, views)
    write_camera_model(views, model)
    calib_dir = tmp_path / "calibration"
    path = calibrate_scan_dir(views, calib_dir, min_views_per_eye=4)
    doc = json.loads(path.read_text())
    assert doc["summary"]["views_total"] == 4 * STOPS and doc["cameras"]["eyes"]
    with pytest.raises(FileExistsError):
        calibrate_scan_dir(views, calib_dir, min_views_per_eye=4)
    with pytest.raises(Exception, match="eye .* ring marker in 4 of 4 views; at least 5"):
        calibrate_scan_dir(views, tmp_path / "c2", min_views_per_eye=STOPS + 1)
    out = dataset_from_scan(views, calib_dir, tmp_path / "capture", masking="none")
    assert validate_dataset(out.parent) == []
    meta = json.loads(out.read_text())["botanybot"]
    assert max(d["mm"] for d in meta["drift_vs_calibration_pass"].values()) < 1e-6
    # a camera knocked between the passes: the scan is refused
    ref = json.loads((calib_dir / CALIBRATION_FILE).read_text())
    T = np.asarray(ref["eyes"]["zed-lower/left"]["T_cam_turntable0"])
    T[0, 3] += 0.01
    ref["eyes"]["zed-lower/left"]["T_cam_turntable0"] = T.tolist()
    (tmp_path / "moved").mkdir()
    (tmp_path / "moved" / CALIBRATION_FILE).write_text(json.dumps(ref))
    with pytest.raises(Exception, match="zed-lower/left moved 10.0 mm"):
        dataset_from_scan(views, tmp_path / "moved", tmp_path / "capture2", masking="none")
    assert not (tmp_path / "capture2").exists()
