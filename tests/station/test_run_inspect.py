"""Registering and inspecting in a run: the pot carried over, per-leaf files, skip, contact,
retries, the annotated twin.  Issue 7's planning code is replaced by the doubles of
inspect_doubles.py (which really drive the simulated devices), so the controller is tested."""

import json

import numpy as np
import pytest
from test_run import journal, make_run, small_station

from drivers.interfaces import SafetyViolation
from station import leaf_files
from station.journal import replay, sha256_file
from station.run import RunError, create_run

INSPECT = "inspect: true\nleaves:\n  select: all\n"


def inspect_run(tmp_path, **kw):
    run_dir, run = make_run(tmp_path, **kw)
    run.recipe["inspect"] = run.inspect_enabled = True
    run.recipe["leaves"]["select"] = "all"
    run.recipe["coverage_threshold"] = 0.6
    run.recipe["retries"]["leaf_attempts"] = 2
    return run_dir, run


def parked_at_annotating(seen):
    def on_state(run, state):
        if state == "annotating":
            seen.append(run.bus.tool_not_parked())
    return on_state


def test_a_run_carries_the_pot_over_registers_and_inspects_every_leaf(tmp_path, doubles):
    parked = []
    run_dir, run = inspect_run(tmp_path, on_state=parked_at_annotating(parked))
    assert run.execute() == "done"
    h = replay(run_dir)
    assert h.stages_done == ["calibrating", "scanning", "reconstructing", "modeling",
                             "registering", "inspecting", "annotating"]
    cmds = journal(run_dir, "command")
    place = [i for i, c in enumerate(cmds) if c["command"] == "place_plant"]
    assert cmds[place[0]]["state"] == "registering.transferring"
    assert cmds[place[0]]["args"] == ["inspection"]
    insp_tt = [i for i, c in enumerate(cmds) if c["device"] == "inspection-turntable"]
    assert place[0] < insp_tt[0]  # nothing turns at the inspection site before the pot is on
    # the leaves: 2 inspected at once, 4 short then inspected at the second try, 6 skipped
    done = h.leaves_done
    assert {k: v["status"] for k, v in done.items()} == {"2": "inspected", "4": "inspected",
                                                        "6": "skipped"}
    assert "no collision-free plan" in done["6"]["reason"]
    assert done["4"]["attempts"] == 2 and done["4"]["coverage"] == pytest.approx(0.8)
    for leaf, n in ((2, 1), (4, 2)):
        d = leaf_files.leaf_dir(run_dir, leaf)
        assert (d / "plan.json").exists()
        cov = json.loads((d / "coverage.json").read_text())
        assert [a["attempt"] for a in cov["attempts"]] == list(range(1, n + 1))
        for a in cov["attempts"]:
            assert a["predicted"] == pytest.approx(a["achieved"] + 0.05)
            assert set(a["images"]) == {"before", "after"}
            for img in a["images"].values():
                assert (d / img).exists() and h.artifacts[str((d / img).relative_to(run_dir))] \
                    == sha256_file(d / img)
    assert not (leaf_files.leaf_dir(run_dir, 6) / "attempt-1").exists()
    # every leaf command is tagged with its leaf; the retry realigns with the arm parked
    leaf_cmds = [c for c in cmds if c["state"].startswith("inspecting.") and
                 c["state"] != "inspecting.selecting"]
    assert leaf_cmds and all("leaf" in c for c in leaf_cmds)
    dests = [r["dest"] for r in journal(run_dir, "transition")]
    i = dests.index("inspecting.retracting")
    assert "inspecting.aligning" in dests[i:]  # leaf 4's second attempt aligns again
    assert parked == [None]  # the arm is back at park when the run annotates


def test_unexpected_contact_ends_the_leaf_safely_and_the_run_goes_on(tmp_path, doubles):
    parked = []
    run_dir, run = inspect_run(tmp_path, on_state=parked_at_annotating(parked))
    run.recipe["_contact_leaves"] = [2]
    assert run.execute() == "done"
    done = replay(run_dir).leaves_done
    assert done["2"]["status"] == "contact" and "ring–leaf-9" in done["2"]["reason"]
    assert done["4"]["status"] == "inspected"  # the next leaf is inspected as usual
    contact = journal(run_dir, "contact")
    assert len(contact) == 1 and contact[0]["step"] == "manipulate"
    # the leaf ended there: nothing captured of it, the arm parked, the run went on
    recs = journal(run_dir)
    k = recs.index(contact[0])
    assert recs[k + 1]["kind"] == "transition" and recs[k + 1]["dest"] == "inspecting.retracting"
    assert not leaf_files.attempts(run_dir, 2)
    assert parked == [None]


def test_a_contact_the_arm_could_not_back_out_of_stops_the_run_for_the_operator(tmp_path,
                                                                                doubles,
                                                                                monkeypatch):
    import inspect_doubles

    def stuck(self, call, arm):  # the loop's back-out failed: the arm stays at the leaf
        self._move(call, arm, [0.08, 0, 0, 0, 0, 0, 0])
        raise inspect_doubles.ContactDetected(arm.name, "contact: ring–pot (double)")

    monkeypatch.setattr(inspect_doubles.DoubleLeafInspection, "manipulate", stuck)
    run_dir, run = inspect_run(tmp_path)
    assert run.execute() == "fault"
    assert run.fault_info["state"] == "inspecting.retracting"
    assert "an operator must clear it" in run.fault_info["message"]
    assert not run.fault_info["retryable"]


def test_a_leaf_with_no_other_plan_after_a_short_attempt_is_reported_short(tmp_path, doubles):
    run_dir, run = inspect_run(tmp_path)
    run.recipe["_coverages"] = {2: [0.3], 4: [0.9], 6: [0.7]}  # leaf 2: one π only
    assert run.execute() == "done"
    done = replay(run_dir).leaves_done
    assert done["2"]["status"] == "short" and "no other π" in done["2"]["reason"]
    assert done["2"]["attempts"] == 1
    assert {done["4"]["status"], done["6"]["status"]} == {"inspected"}


def test_the_operator_skips_a_leaf(tmp_path, doubles):
    parked = []

    def on_state(run, state):
        if state == "inspecting.positioning" and run.leaf == 2:
            run.request("skip_leaf")
        parked_at_annotating(parked)(run, state)

    run_dir, run = inspect_run(tmp_path, on_state=on_state)
    assert run.execute() == "done"
    done = replay(run_dir).leaves_done
    assert done["2"]["status"] == "skipped" and done["2"]["reason"] == "skipped by the operator"
    assert parked == [None]


def test_the_operator_may_not_handle_the_pot_while_the_arm_is_out(tmp_path, doubles):
    from station.station_file import open_station

    _, run = inspect_run(tmp_path)
    with open_station(small_station(tmp_path), plant="pepper-1", seed=0) as devices:
        run.attach(devices)
        from drivers.interfaces import JointTrajectory

        q = np.asarray(devices.arm.joint_positions())
        devices.arm.execute(JointTrajectory([0.0, 0.5], [q, q + [0.1, 0, 0, 0, 0, 0, 0]]))
        with pytest.raises(SafetyViolation, match="not at its safe pose"):
            run.bus.call(devices.operator, "place_plant", "inspection")
    run.journal.close()


def test_a_hand_eye_named_by_the_station_file_is_used_and_said_so(tmp_path, doubles,
                                                                   monkeypatch):
    from station import stages_pipeline

    monkeypatch.undo()  # the real hand-eye step, the doubles elsewhere
    from test_run import _all_doubles

    for name, fn in _all_doubles().items():
        if name != "hand_eye":
            monkeypatch.setattr(stages_pipeline, name, fn)
    T = np.eye(4)
    T[:3, 3] = [0.4, -0.5, 0.25]
    he = tmp_path / "calib" / "hand_eye.json"
    he.parent.mkdir()
    he.write_text(json.dumps({"T_base_cam": T.tolist(), "rms_px": 0.2}))
    text = small_station(tmp_path).read_text().replace(
        "    exposure: 0.008\n", "    exposure: 0.008\n    hand_eye: calib/hand_eye.json\n", 1)
    st = tmp_path / "with-he.yaml"
    st.write_text(text)
    run_dir, run = inspect_run(tmp_path, station=st)
    assert run.execute() == "done"
    got = json.loads((run_dir / "hand-eye" / "hand_eye.json").read_text())
    assert np.allclose(got["T_base_cam"], T) and got["source"].startswith("station file")
    notes = [r["text"] for r in journal(run_dir, "note") if r["text"].startswith("hand-eye")]
    assert notes == ["hand-eye: T_base_cam from the station file (inspection.camera.hand_eye); "
                     "not calibrated in this run"]
    assert not [c for c in journal(run_dir, "command") if c["command"] == "mount_board"]
    # a station file naming a file that is not a hand-eye result: refused before anything runs
    he.write_text(json.dumps({"T_base_cam": [[1, 2], [3, 4]]}))
    with pytest.raises(RunError, match=r"with-he.yaml:\d+: inspection.camera.hand_eye: .*"
                                       r"not a rigid 4×4"):
        create_run(tmp_path / "run.yaml", st, tmp_path / "refused")
    assert not (tmp_path / "refused").exists()


def test_the_annotated_twin_indexes_every_leaf_by_id(tmp_path):
    import jsonschema

    from station.annotated_twin import annotate_twin, schema

    twin = {"format": "botany-bot-twin", "version": 1, "units": "m", "frame_source": "pot",
            "T_input_plant": np.eye(4).tolist(),
            "input": {"path": "s.ply", "kind": "splats", "n_points": 3, "units": "m",
                      "up": "z"}, "detector": "ours", "notes": [],
            "components": [{"id": i, "class": c, "centre": [0, 0, 0.1 * i],
                            "direction": [1, 0, 0], "n_points": 1, "ply": f"c{i}.ply"}
                           for i, c in ((1, "main_stem"), (2, "leaf_top"), (3, "leaf_bottom"),
                                        (4, "leaf_top"))]}
    (tmp_path / "twin.json").write_text(json.dumps(twin))
    for k, c in ((1, 0.3), (2, 0.7)):
        tmp = leaf_files.attempt_scratch(tmp_path, 2, k)
        (tmp / "after.png").write_bytes(b"png")
        leaf_files.commit_attempt(tmp_path, 2, k, tmp, {
            "predicted": c + 0.1, "achieved": c, "images": {"after": "after.png"},
            "params": {"theta": 0.5, "primitive": "push"}}, threshold=0.6)
    done = {"2": {"status": "inspected"}, "3": {"status": "skipped", "reason": "no plan"}}
    doc = annotate_twin(tmp_path, tmp_path / "twin.json", done, threshold=0.6)
    jsonschema.validate(doc, schema())
    by_id = {c["id"]: c for c in doc["components"]}
    assert "inspection" not in by_id[1]  # stems are not annotated
    a = by_id[2]["inspection"]
    assert a["outcome"] == "inspected" and a["achieved_coverage"] == pytest.approx(0.7)
    assert a["predicted_coverage"] == pytest.approx(0.8)
    assert [x["images"]["after"] for x in a["attempts"]] == [
        "inspection/2/attempt-1/after.png", "inspection/2/attempt-2/after.png"]
    assert a["attempts"][1]["params"]["primitive"] == "push"
    assert by_id[3]["inspection"]["outcome"] == "skipped"
    assert by_id[3]["inspection"]["reason"] == "no plan"
    assert by_id[4]["inspection"]["outcome"] == "not_inspected"
    bad = json.loads(json.dumps(doc))
    bad["components"][1]["inspection"]["outcome"] = "great"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema())


def test_a_leaf_whose_stored_loop_state_does_not_load_is_planned_afresh(tmp_path, doubles,
                                                                         monkeypatch):
    import inspect_doubles

    from station.run import open_run

    def stop_after_first_capture(run, state):
        if state == "inspecting.verifying" and run.leaf == 4 and run.leaf_attempt == 1:
            run.press_e_stop("test")

    run_dir, run = inspect_run(tmp_path, on_state=stop_after_first_capture)
    assert run.execute() == "e_stopped"
    assert len(leaf_files.attempts(run_dir, 4)) == 1

    def broken(cls, ctx, d):
        raise ValueError("not enough values to unpack (expected 7, got 6)")

    monkeypatch.setattr(inspect_doubles.DoubleLeafInspection, "from_json", classmethod(broken))
    again = open_run(run_dir)
    again.recipe.update(run.recipe)  # the test's recipe (set in memory) and coverages
    again.inspect_enabled = True
    assert again.execute() == "done"
    done = replay(run_dir).leaves_done
    assert done["4"]["status"] == "inspected" and done["4"]["attempts"] == 2
    notes = [r["text"] for r in journal(run_dir, "note") if "planning afresh" in r["text"]]
    assert notes and "leaf 4" in notes[0]


# every registering / inspecting state that drives a device, each kind of fault reply
INSPECT_DEVICE_STATES = [
    ("registering.transferring", "operator", "place_plant", "timeout"),
    ("inspecting.aligning", "inspection-turntable", "rotate", "fault"),
    ("inspecting.aligning", "brio", "capture", "timeout"),
    ("inspecting.positioning", "yumi-right", "execute", "fault"),
    ("inspecting.manipulating", "yumi-right", "execute", "timeout"),
    ("inspecting.capturing", "brio", "capture", "fault"),
    ("inspecting.retracting", "yumi-right", "execute", "timeout"),
]


@pytest.mark.parametrize("state,device,command,kind", INSPECT_DEVICE_STATES,
                         ids=[f"{s[0]}-{s[1]}-{s[3]}" for s in INSPECT_DEVICE_STATES])
def test_a_device_fault_in_each_inspection_state_goes_to_fault_then_retries(
        tmp_path, doubles, state, device, command, kind):
    from test_run import _inject_on_entry, assert_one_fault_then_retried

    run_dir, run = inspect_run(tmp_path, on_state=_inject_on_entry(state, device, command, kind))
    assert run.execute() == "done"
    assert_one_fault_then_retried(run_dir, state, kind)
    h = replay(run_dir)
    assert h.stages_done[-3:] == ["registering", "inspecting", "annotating"]
    assert {k: v["status"] for k, v in h.leaves_done.items()} == {
        "2": "inspected", "4": "inspected", "6": "skipped"}
