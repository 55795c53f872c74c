"""The main job on the simulated station: faults, retries, pause, abort, e-stop, timeouts.

The pipeline stages of other issues are replaced here by small deterministic test doubles
(:func:`install_doubles`) so these tests exercise the controller alone and stay fast; the
real stages run in tests/station/test_run_e2e.py.
"""

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.atomic_files import fsync_write
from drivers.interfaces import DeviceState, SafetyViolation
from station import stages_pipeline
from station.journal import read_records, replay, sha256_file
from station.run import create_run, open_run
from station.scan import read_index
from station.stages import views_on_disk

TINY = """\
name: tiny
plant: pepper-1
seed: 3
scan:
  stops: 2
inspect: false
leaves:
  select: none
retries:
  max_attempts: 3
  backoff_s: 0.01
  backoff_factor: 2.0
  on_fault: {on_fault}
timeouts_s:
  reconstructing: {recon_timeout}
"""


# ---- test doubles for the stages other issues build ------------------------------------------


def _digest_views(views_dir: Path) -> str:
    return "".join(v.sha256[:8] for v in read_index(views_dir))


def double_calibrate(run, views_dir, out):
    with stages_pipeline.staged_output(run, out, "calibrating") as tmp:
        if tmp is not None:
            fsync_write(tmp / "calibration.json",
                        json.dumps({"views": _digest_views(views_dir)}).encode())


def double_reconstruct(run, scan_dir, calibration, capture, splats):
    delay = float(run.recipe.get("_double_delay", 0.0))
    time.sleep(delay)
    with stages_pipeline.staged_output(run, splats, "reconstructing") as tmp:
        if tmp is not None:
            fsync_write(tmp / "splats.ply", _digest_views(scan_dir).encode())


def double_model(run, splats, twin):
    with stages_pipeline.staged_output(run, twin, "modeling") as tmp:
        if tmp is not None:
            fsync_write(tmp / "twin.json", json.dumps(
                {"from": sha256_file(Path(splats) / "splats.ply")}).encode())


def double_annotate(run, twin_dir, inspection, report):
    with stages_pipeline.staged_output(run, report, "annotating") as tmp:
        if tmp is not None:
            fsync_write(tmp / "summary.json", (Path(twin_dir) / "twin.json").read_bytes())
    return {"leaves_found": 0}


def _all_doubles():
    from inspect_doubles import DOUBLES

    return {"calibrate": double_calibrate, "reconstruct": double_reconstruct,
            "model": double_model, "annotate": double_annotate, **DOUBLES}


def install_doubles(target=stages_pipeline):
    for name, fn in _all_doubles().items():
        setattr(target, name, fn)


SIM_STATION = Path(__file__).resolve().parents[2] / "config" / "station.sim.yaml"


def small_station(tmp_path, scale=0.25, text=None) -> Path:
    """The simulated station with every camera at ``scale`` of its resolution (fast renders)."""
    import yaml

    d = yaml.safe_load(text or SIM_STATION.read_text())

    def lens(k):
        for f in ("fx", "fy", "cx", "cy"):
            k[f] = k[f] * scale

    for cam in d["scan"]["stereo_cameras"]:
        cam["resolution"] = [int(round(v * scale)) for v in cam["resolution"]]
        lens(cam["left"])
        lens(cam["right"])
    brio = d["inspection"]["camera"]
    brio["resolution"] = [int(round(v * scale)) for v in brio["resolution"]]
    lens(brio["intrinsics"])
    p = tmp_path / "station.small.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return p


def make_run(tmp_path, name="run", on_fault="retry", recon_timeout=60, extra="", station=None,
             **kw):
    rp = tmp_path / f"{name}.yaml"
    rp.write_text(TINY.format(on_fault=on_fault, recon_timeout=recon_timeout) + extra)
    run_dir = create_run(rp, station or small_station(tmp_path), tmp_path / name)
    return run_dir, open_run(run_dir, **kw)


def journal(run_dir, kind=None):
    recs = read_records(Path(run_dir) / "journal.jsonl")
    return [r for r in recs if kind is None or r["kind"] == kind]


def captures_per_stop(run_dir):
    out = {}
    for r in journal(run_dir, "artifact"):
        if "stop" in r:
            key = (r["path"].split("/images/")[0], r["stop"], r["eye"])
            out[key] = out.get(key, 0) + 1
    return out


# ---- the tests -----------------------------------------------------------------------------


def test_a_run_goes_end_to_end_and_journals_everything(tmp_path, doubles):
    run_dir, run = make_run(tmp_path)
    assert run.execute() == "done"
    h = replay(run_dir)
    assert h.outcome == "done"
    assert h.stages_done == ["calibrating", "scanning", "reconstructing", "modeling",
                             "annotating"]
    dests = [r["dest"] for r in journal(run_dir, "transition")]
    assert dests[0] == "calibrating.rotating" and dests[-1] == "done"
    assert "scanning.capturing" in dests and "registering" not in dests
    cmds = journal(run_dir, "command")
    assert sum(c["command"] == "rotate_to" for c in cmds) == 4  # 2 stops × 2 passes
    assert sum(c["command"] == "capture" for c in cmds) == 8  # … × 2 stereo cameras
    views = captures_per_stop(run_dir)
    assert len(views) == 16 and set(views.values()) == {1}  # 2 × 2 × 4 eyes, each once
    for rel, sha in h.artifacts.items():
        assert sha256_file(run_dir / rel) == sha
    assert (run_dir / "recipe.yaml").exists() and (run_dir / "report" / "summary.json").exists()



def test_a_run_directory_given_relative_to_the_working_directory_works(tmp_path, doubles,
                                                                        monkeypatch):
    """`botanybot run` with no --out makes runs/<id> relative to the cwd: paths must not double."""
    rp = tmp_path / "rel.yaml"
    rp.write_text(TINY.format(on_fault="retry", recon_timeout=60))
    station = small_station(tmp_path)
    monkeypatch.chdir(tmp_path)
    run_dir = create_run(rp, station, Path("runs") / "rel")
    assert not run_dir.is_absolute()
    assert open_run(run_dir).execute() == "done"
    assert not (tmp_path / "runs" / "rel" / "runs").exists()
    assert replay(tmp_path / "runs" / "rel").outcome == "done"

# every state that drives a device, each kind of fault reply (garbage: the station-file test)
DEVICE_STATES = [("calibrating.rotating", "scan-turntable", "rotate", "timeout"),
                 ("calibrating.capturing", "zed-upper", "capture", "fault"),
                 ("scanning.rotating", "scan-turntable", "rotate", "fault"),
                 ("scanning.capturing", "zed-lower", "capture", "timeout")]


def _inject_on_entry(state, device, command, kind, count=1):
    armed = []

    def hook(run, entered):
        if entered == state and not armed:
            dev = {d.name: d for d in run.devices.all()}[device]
            dev.faults.inject(device, kind, command, count=count)  # the sim's fault plan
            armed.append(entered)

    return hook


def assert_one_fault_then_retried(run_dir, state, kind):
    """One fault, in ``state``, of the injected kind; the machine went back to that stage."""
    faults = journal(run_dir, "fault")
    assert len(faults) == 1 and faults[0]["state"] == state
    assert faults[0]["error"] == ("DeviceTimeout" if kind == "timeout" else "DeviceFault")
    dests = [r["dest"] for r in journal(run_dir, "transition")]
    i = dests.index("fault")
    assert dests[i + 1].split(".")[0] == state.split(".")[0]  # retried the same stage


@pytest.mark.parametrize("state,device,command,kind", DEVICE_STATES,
                         ids=[f"{s[0]}-{s[3]}" for s in DEVICE_STATES])
def test_a_device_fault_in_each_state_goes_to_fault_then_retries(tmp_path, doubles, state,
                                                                 device, command, kind):
    run_dir, run = make_run(tmp_path, on_state=_inject_on_entry(state, device, command, kind))
    assert run.execute() == "done"
    assert_one_fault_then_retried(run_dir, state, kind)
    assert journal(run_dir, "retry")[0]["attempt"] == 2
    assert set(captures_per_stop(run_dir).values()) == {1}  # nothing captured twice


def test_with_on_fault_stop_the_run_stays_in_fault_and_resume_continues(tmp_path, doubles):
    hook = _inject_on_entry("scanning.capturing", "zed-lower", "capture", "fault")
    run_dir, run = make_run(tmp_path, on_fault="stop", on_state=hook)
    assert run.execute() == "fault"
    before = views_on_disk(run_dir)
    assert replay(run_dir).last_state == "fault" and not journal(run_dir, "retry")
    again = open_run(run_dir)
    assert again.execute() == "done"
    after = views_on_disk(run_dir)
    assert all(after[k] == v for k, v in before.items())
    assert set(captures_per_stop(run_dir).values()) == {1}
    assert replay(run_dir).sessions == 2


def test_retries_are_limited_and_back_off(tmp_path, doubles):
    hook = _inject_on_entry("scanning.rotating", "scan-turntable", "rotate", "timeout", count=10)
    run_dir, run = make_run(tmp_path, on_state=hook)
    assert run.execute() == "fault"
    retries = journal(run_dir, "retry")
    assert [r["attempt"] for r in retries] == [2, 3]  # max_attempts: 3
    assert retries[1]["after_s"] == pytest.approx(2 * retries[0]["after_s"])
    assert len(journal(run_dir, "fault")) == 3


def test_a_stage_not_built_is_a_clear_fault_and_never_retried(tmp_path, doubles, monkeypatch):
    def not_built(run, ctx, leaf, plan=None):
        return stages_pipeline.attach("plans.no_inspection_loop", "LeafInspection",
                                      "inspecting.selecting", 7)

    monkeypatch.setattr(stages_pipeline, "leaf_inspection", not_built)
    run_dir, run = make_run(tmp_path, extra="")
    run.recipe["inspect"] = run.inspect_enabled = True
    run.recipe["leaves"]["select"] = "all"
    assert run.execute() == "fault"
    f = run.fault_info
    assert f["error"] == "not_built", f
    assert f["state"] == "inspecting.selecting"
    assert "is not built yet (issue 7)" in f["message"]
    assert not journal(run_dir, "retry")  # not a device fault: nothing to retry


def test_e_stop_mid_scan_stops_all_motion_at_once_and_refuses_commands(tmp_path, doubles):
    hits = []

    def hook(run, state):
        if state == "scanning.capturing" and not hits:
            hits.append(state)
            threading.Thread(target=run.press_e_stop, args=("test",)).start()

    run_dir, run = make_run(tmp_path, on_state=hook, extra="")
    assert run.execute() == "e_stopped"
    stop = journal(run_dir, "e_stop")[0]
    assert set(stop["stopped"]) == {"scan-turntable", "inspection-turntable"}
    # the run's devices are stopped in the drivers: a move now is refused there too
    assert run.devices.scan_turntable.state() in (DeviceState.ESTOPPED,
                                                  DeviceState.DISCONNECTED)
    with pytest.raises(SafetyViolation, match="e-stopped"):
        run.bus.call(run.devices.scan_turntable, "rotate_to", 0.0)
    # a new session (after the operator resets the station) continues and completes
    assert open_run(run_dir).execute() == "done"
    assert set(captures_per_stop(run_dir).values()) == {1}


def test_e_stop_in_every_state_stops_every_moving_device(tmp_path):
    from station.machine import leaf_states
    from station.station_file import open_station

    rp = tmp_path / "r.yaml"
    rp.write_text(TINY.format(on_fault="retry", recon_timeout=60).replace(
        "inspect: false", "inspect: true"))
    run = open_run(create_run(rp, None, tmp_path / "r"))
    with open_station(small_station(tmp_path), plant="pepper-1", seed=0) as devices:
        run.attach(devices)
        for state in [s for s in leaf_states() if s != "e_stopped"]:
            for tt in (devices.scan_turntable, devices.inspection_turntable):
                tt.reset()  # the operator's reset between trials
            devices.arm.reset_estop()
            run.bus.estopped.clear()
            run.machine.set_state(state)
            run.press_e_stop("test")
            assert run.state == "e_stopped", state
            assert devices.scan_turntable.state() == DeviceState.ESTOPPED, state
            assert devices.inspection_turntable.state() == DeviceState.ESTOPPED, state
            assert devices.arm._estop.is_set(), state
            with pytest.raises(SafetyViolation):
                run.bus.call(devices.arm, "execute", None)
    assert len(journal(run.run_dir, "e_stop")) == len(leaf_states()) - 1
    run.journal.close()


def test_pause_holds_at_a_step_boundary_and_resume_continues(tmp_path, doubles):
    paused = []

    def hook(run, state):
        if state == "scanning.rotating" and not paused:
            paused.append(time.monotonic())
            run.request("pause")
        if state == "paused":
            threading.Timer(0.3, run.request, args=("resume",)).start()

    run_dir, run = make_run(tmp_path, on_state=hook)
    assert run.execute() == "done"
    dests = [r["dest"] for r in journal(run_dir, "transition")]
    i = dests.index("paused")
    assert dests[i - 1] == "scanning.rotating" and dests[i + 1] == "scanning.rotating"
    t = {r["dest"]: r["t"] for r in journal(run_dir, "transition")}
    assert set(captures_per_stop(run_dir).values()) == {1}
    assert t["reconstructing"] - paused[0] >= 0.3 - 0.05


def test_abort_ends_the_run_and_resume_refuses_it(tmp_path, doubles):
    from station.run import RunError

    def hook(run, state):
        if state == "scanning.capturing":
            run.request("abort")

    run_dir, run = make_run(tmp_path, on_state=hook)
    assert run.execute() == "aborted"
    with pytest.raises(RunError, match="aborted"):
        open_run(run_dir)


def test_a_state_timeout_is_a_fault_and_resume_finishes(tmp_path, doubles):
    run_dir, run = make_run(tmp_path, recon_timeout=0.2)
    run.recipe["_double_delay"] = 0.6
    t0 = time.monotonic()
    assert run.execute() == "fault"
    assert time.monotonic() - t0 < 30
    assert journal(run_dir, "timeout")[0]["state"] == "reconstructing"
    assert run.fault_info["error"] == "timeout"
    time.sleep(0.6)  # the abandoned step ends (a new process would not have it at all)
    again = open_run(run_dir)
    assert again.execute() == "done"
    assert not (run_dir / "splats.partial").exists()


def test_interlocks_guard_the_inspection_turntable_and_the_arm(tmp_path):
    from drivers.interfaces import JointTrajectory
    from station.station_file import open_station

    rp = tmp_path / "r.yaml"
    rp.write_text(TINY.format(on_fault="retry", recon_timeout=60))
    run = open_run(create_run(rp, None, tmp_path / "r"))
    with open_station(small_station(tmp_path), plant="pepper-1", seed=0) as devices:
        run.attach(devices)
        tt, arm = devices.inspection_turntable, devices.arm
        assert run.bus.call(tt, "rotate_to", 0.5) == pytest.approx(0.5, abs=1e-3)  # parked
        q0 = arm.joint_positions()
        q1 = q0.copy()
        q1[6] += 0.2
        arm.execute(JointTrajectory([0.0, 1.0], [q0, q1]))
        with pytest.raises(SafetyViolation, match="not at its safe pose"):
            run.bus.call(tt, "rotate_to", 1.0)
        arm.execute(JointTrajectory([0.0, 1.0], [q1, q0]))
        run.bus.call(tt, "rotate_to", 1.0)  # parked again: allowed
        moving = type(tt.status())(tt.status().angle, True, tt.status().state)
        tt.status = lambda: moving  # the plate reports it is turning
        with pytest.raises(SafetyViolation, match="turntable is moving"):
            arm.execute(JointTrajectory([0.0, 1.0], [q0, q1]))
        assert np.allclose(arm.joint_positions(), q0)  # nothing moved
    run.journal.close()


def test_a_fault_armed_in_the_station_file_reaches_the_run(tmp_path, doubles):
    st = SIM_STATION.read_text()
    st = st.replace("sim:\n", "sim:\n  faults:\n    - {device: zed-upper, kind: garbage, "
                              "command: capture, count: 1}\n", 1)
    run_dir, run = make_run(tmp_path, station=small_station(tmp_path, text=st))
    assert run.execute() == "done"
    f = journal(run_dir, "fault")
    assert len(f) == 1 and "unparseable reply" in f[0]["message"]


def test_a_station_file_fault_on_an_unknown_device_is_refused(tmp_path):
    from station.station_file import open_station
    from station.yaml_source import ConfigError

    st = (Path(__file__).resolve().parents[2] / "config" / "station.sim.yaml").read_text()
    st = st.replace("sim:\n", "sim:\n  faults:\n    - {device: zed-middle, kind: timeout}\n", 1)
    sp = tmp_path / "station.yaml"
    sp.write_text(st)
    with pytest.raises(ConfigError, match=r"sim.faults\[0\].device: no device 'zed-middle'"):
        open_station(sp)


@pytest.mark.parametrize("coverages,status,triggers", [
    ([0.8], "inspected", ["verified"]),
    ([0.2, 0.7], "inspected", ["reattempt", "verified"]),
    ([0.2, 0.3], "short", ["reattempt", "verified"]),
])
def test_verifying_loops_back_while_coverage_is_short_and_attempts_are_left(
        tmp_path, coverages, status, triggers):
    from station.stages import STEPS

    run_dir, run = make_run(tmp_path, extra="coverage_threshold: 0.6\n")
    run.recipe["retries"]["leaf_attempts"] = 2
    run.leaf, run.leaf_attempt = 7, 1

    class Loop:  # the leaf's LeafInspection: another π is always left
        def adjust(self, measured):
            return True

        def to_json(self):
            return {}

    run.inspection = Loop()
    got = []
    from station import leaf_files

    for k, c in enumerate(coverages, 1):
        tmp = leaf_files.attempt_scratch(run_dir, 7, k)
        leaf_files.commit_attempt(run_dir, 7, k, tmp, {"predicted": c, "achieved": c},
                                  threshold=0.6)
        got.append(STEPS["inspecting.verifying"](run))
        if got[-1] == "reattempt":  # retracting chooses the next π (here: always one)
            from station.stages_inspect import _next_attempt

            assert _next_attempt(run) and run.leaf_attempt == k + 1
    assert got == triggers and run.leaf_status == status
    checks = journal(run_dir, "leaf_check")
    assert [c["attempt"] for c in checks] == list(range(1, len(coverages) + 1))
    run.journal.close()


def test_run_refuses_a_directory_that_holds_a_run_and_resume_of_a_done_run_does_nothing(
        tmp_path, doubles, capsys):
    from station.cli import main

    run_dir, run = make_run(tmp_path)
    assert run.execute() == "done"
    n = len(journal(run_dir))
    rp = tmp_path / "run.yaml"
    assert main(["run", str(rp), "--out", str(run_dir), "--quiet"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main(["resume", str(run_dir), "--quiet"]) == 0
    assert "already done" in capsys.readouterr().out
    assert len(journal(run_dir)) == n  # nothing appended, nothing redone
    assert main(["resume", str(tmp_path / "nothing"), "--quiet"]) == 2


def test_the_park_pose_comes_from_the_station_file(tmp_path):
    import yaml

    from station.station_file import open_station

    d = yaml.safe_load(small_station(tmp_path).read_text())
    d["inspection"]["arm"]["park_deg"] = [15.0, -60.0, -20.0, -25.0, -35.0, -5.0, -35.0]
    sp = tmp_path / "parked.yaml"
    sp.write_text(yaml.safe_dump(d))
    rp = tmp_path / "r.yaml"
    rp.write_text(TINY.format(on_fault="retry", recon_timeout=60))
    run = open_run(create_run(rp, sp, tmp_path / "r"))
    with open_station(sp, plant="pepper-1", seed=0) as devices:
        run.attach(devices)  # the sim arm starts at its home, 10° from this park on joint 1
        with pytest.raises(SafetyViolation, match=r"joint 1 is 10.0° from park"):
            run.bus.call(devices.inspection_turntable, "rotate_to", 1.0)
    assert not journal(run.run_dir, "note")  # no fallback note: the file gave the pose
    run.journal.close()


def test_e_stop_halts_an_arm_motion_in_flight_at_once(tmp_path):
    """A 2 s trajectory on a real-time simulated arm; the e-stop 0.3 s in ends it there."""
    from drivers.interfaces import DeviceFault, JointTrajectory
    from sim.arm import SimArm
    from station.journal import Journal
    from station.run_devices import DeviceBus
    from station.station_file import StationDevices, open_station

    with open_station(small_station(tmp_path), plant="pepper-1", seed=0,
                      with_arm=False) as st:
        arm = SimArm("yumi-right", realtime=True)
        with arm:
            devices = StationDevices(st.scan_turntable, st.stereo_cameras,
                                     st.inspection_turntable, st.inspection_camera, arm, None)
            bus = DeviceBus(devices, Journal(tmp_path / "j"), park_q=arm.joint_positions())
            q0 = arm.joint_positions()
            q1 = q0.copy()
            q1[6] += 0.3
            err = {}

            def move():
                try:
                    bus.call(arm, "execute", JointTrajectory([0.0, 2.0], [q0, q1]))
                except DeviceFault as e:
                    err["e"] = e

            t = threading.Thread(target=move)
            t0 = time.monotonic()
            t.start()
            time.sleep(0.3)
            bus.e_stop("test")
            t.join(2.0)
            elapsed = time.monotonic() - t0
            assert "e-stopped" in str(err["e"]) and elapsed < 1.0
            assert abs(arm.joint_positions()[6] - q0[6]) < 0.3 * 0.5  # stopped part way
            assert st.scan_turntable.state() == DeviceState.ESTOPPED


def test_inspect_with_no_leaves_selected_skips_registering_and_inspecting(tmp_path, doubles):
    rp = tmp_path / "r.yaml"
    rp.write_text(TINY.format(on_fault="retry", recon_timeout=60).replace(
        "inspect: false", "inspect: true"))  # leaves: select: none
    run_dir = create_run(rp, small_station(tmp_path), tmp_path / "run")
    run = open_run(run_dir)
    assert run.recipe["inspect"] is True and not run.inspect_enabled
    assert run.execute() == "done"
    assert "registering" not in [r["dest"] for r in journal(run_dir, "transition")]


def test_abort_during_a_long_computation_does_not_wait_for_it(tmp_path, doubles):
    asked = []

    def ask(run):
        asked.append(time.monotonic())
        run.request("abort")

    def hook(run, state):
        if state == "reconstructing":
            threading.Timer(0.2, ask, args=(run,)).start()

    run_dir, run = make_run(tmp_path, on_state=hook)
    run.recipe["_double_delay"] = 8.0
    assert run.execute() == "aborted"
    assert time.monotonic() - asked[0] < 4.0  # the 8 s computation is not waited for
    assert not (run_dir / "splats").exists()  # nothing half-made looks finished
