"""The real registering stage on the simulated station, scored against simulator truth:
`botanybot calibrate hand-eye` (the set-up command) and a run's own hand-eye, then the plant
located on the inspection plate.  Scan, reconstruction and inspection are the doubles."""

import json
from pathlib import Path

import numpy as np
import pytest
from test_run import _all_doubles, journal, make_run

from plans.hand_eye import pose_error, read_T_base_cam
from sim.station import build_sim_station
from station import stages_pipeline
from station.cli import main
from station.journal import replay
from station.station_file import load_station_file

SIM = Path(__file__).resolve().parents[2] / "config" / "station.sim.yaml"


def truth(seed: int):
    """T_base_cam and T_base_plant (plate at 0) of the simulated station with that seed."""
    st = build_sim_station(load_station_file(SIM).data, seed=seed)
    with st:
        st.operator.place_plant("inspection")
    T_base_world = np.linalg.inv(st.arm.T_world_base)
    return (T_base_world @ st.inspection_camera.camera.T_world_cam,
            T_base_world @ st.world.T_world_plant())


@pytest.fixture()
def registering_for_real(monkeypatch):
    for name, fn in _all_doubles().items():
        if name not in ("hand_eye", "register"):
            monkeypatch.setattr(stages_pipeline, name, fn)


@pytest.mark.slow
def test_the_run_calibrates_hand_eye_itself_and_registers_the_plant(tmp_path,
                                                                    registering_for_real):
    run_dir, run = make_run(tmp_path, station=SIM)
    run.recipe["inspect"] = run.inspect_enabled = True
    run.recipe["leaves"]["select"] = "all"
    assert run.execute() == "done"
    T_base_cam, T_base_plant = truth(run.recipe["seed"])
    he = json.loads((run_dir / "hand-eye" / "hand_eye.json").read_text())
    assert he["source"] == "calibrated in this run"
    mm, deg = pose_error(np.asarray(he["T_base_cam"]), T_base_cam)
    assert mm * 1000 <= 2.0 and deg <= 0.2, (mm * 1000, deg)
    reg = json.loads((run_dir / "registration" / "registration.json").read_text())
    from station.registration_file import read_registration

    r = read_registration(run_dir / "registration" / "registration.json")
    mm, deg = pose_error(r.T_base_plant(0.0), T_base_plant)
    assert mm * 1000 <= 3.0 and deg <= 0.6, (mm * 1000, deg)
    assert len(list((run_dir / "registration").glob("view-*.png"))) == len(reg["angles_rad"])
    cmds = [c["command"] for c in journal(run_dir, "command") if c["device"] == "operator"]
    assert cmds[:3] == ["place_plant", "mount_board", "remove_board"]
    assert "registering" in replay(run_dir).stages_done


@pytest.mark.slow
def test_calibrate_hand_eye_writes_a_file_the_station_file_then_names(tmp_path, capsys):
    out = tmp_path / "hand_eye.json"
    assert main(["calibrate", "hand-eye", "--out", str(out)]) == 0
    T_base_cam, _ = truth(0)
    mm, deg = pose_error(read_T_base_cam(out), T_base_cam)
    assert mm * 1000 <= 2.0 and deg <= 0.2, (mm * 1000, deg)
    assert "hand_eye:" in capsys.readouterr().out
    assert main(["calibrate", "hand-eye", "--out", str(out)]) == 2  # never overwritten
    assert "never overwritten" in capsys.readouterr().err
