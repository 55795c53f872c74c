"""The state machine: the documented diagram is the built one; guards, returns, timeouts."""

import threading
import time
from pathlib import Path

import pytest

from station.machine import (
    OPERATOR_EVENTS,
    STAGE_ORDER,
    TERMINAL,
    build_machine,
    document,
    leaf_states,
)

DOC = Path(__file__).resolve().parents[2] / "docs" / "state-machine.md"


class Model:
    def __init__(self, inspect=True):
        self.return_stage = "calibrating"
        self.inspect_enabled = inspect


def machine(inspect=True, **kw):
    m = Model(inspect)
    build_machine(m, locked=False, **kw)
    return m


def test_the_documented_diagram_is_the_machine_the_code_builds():
    assert DOC.read_text() == document(), (
        "docs/state-machine.md is stale: run `python -m station.machine > docs/state-machine.md`")


def test_every_state_and_operator_event_is_in_the_diagram():
    text = DOC.read_text()
    for s in leaf_states():
        assert s.replace(".", "__") in text
    for ev in OPERATOR_EVENTS:
        assert f": {ev}" in text


def fire(m, *triggers) -> list[str]:
    """Fire ``triggers`` in turn; the state after each."""
    out = []
    for t in triggers:
        getattr(m, t)()
        out.append(m.state)
    return out


def test_a_run_goes_through_every_stage_in_order():
    m = machine()
    seen = fire(m, "start", "rotated", "captured", "all_captured", *["finished"] * 4,
                "transferred", "calibrated", "finished")
    assert fire(m, "selected", "aligned", "positioned", "manipulated", "captured")[-1] == \
        "inspecting.verifying"
    # the retry loop of a leaf: let go, park, align again
    assert fire(m, "reattempt", "realign") == ["inspecting.retracting", "inspecting.aligning"]
    assert fire(m, "aligned", "positioned", "manipulated", "captured", "verified",
                "retracted")[-1] == "inspecting.selecting"
    seen += fire(m, "finished", "finished")
    assert seen == ["calibrating.rotating", "calibrating.capturing", "calibrating.rotating",
                    "calibrating.solving", "scanning.rotating", "reconstructing", "modeling",
                    "registering.transferring", "registering.hand_eye", "registering.locating",
                    "inspecting.selecting", "annotating", "done"]


def test_without_inspection_modeling_goes_straight_to_annotating():
    m = machine(inspect=False)
    m.return_stage = "modeling"
    m.start()
    m.finished()
    assert m.state == "annotating"


@pytest.mark.parametrize("stage", STAGE_ORDER)
def test_fault_retry_and_pause_resume_return_to_the_stage(stage):
    m = machine()
    m.return_stage = stage
    m.start()
    assert m.state.split(".")[0] == stage
    m.fail()
    assert m.state == "fault"
    m.retry()
    assert m.state.split(".")[0] == stage
    m.pause()
    assert m.state == "paused"
    m.finished()  # work triggers are ignored while paused
    assert m.state == "paused"
    m.resume()
    assert m.state.split(".")[0] == stage


@pytest.mark.parametrize("event", ["skip_leaf", "abandon"])
def test_skip_leaf_and_abandon_go_to_retracting_from_any_leaf_step(event):
    m = machine()
    m.return_stage = "inspecting"
    m.start()
    fire(m, "selected", "aligned", "positioned")
    getattr(m, event)()
    assert m.state == "inspecting.retracting"


@pytest.mark.parametrize("state", [s for s in leaf_states() if s != "e_stopped"])
def test_e_stop_is_accepted_in_every_state(state):
    m = Model()
    build_machine(m, locked=False, initial=state)
    assert m.state == state
    m.e_stop()
    assert m.state == "e_stopped"


def test_terminal_states_accept_no_work_trigger():
    for state in TERMINAL:
        m = Model()
        build_machine(m, locked=False, initial=state)
        for trig in ("start", "finished", "retry", "resume"):
            getattr(m, trig)()
            assert m.state == state


def test_a_state_timeout_calls_back():
    fired = threading.Event()
    m = Model()
    build_machine(m, timeouts={"scanning": 0.05}, on_timeout=lambda *a: fired.set())
    m.return_stage = "scanning"
    m.start()
    m.rotated()  # moving between the stage's steps keeps the stage's timer
    assert fired.wait(2.0)


def test_leaving_a_state_cancels_its_timeout():
    fired = threading.Event()
    m = Model()
    build_machine(m, timeouts={"scanning": 0.1}, on_timeout=lambda *a: fired.set())
    m.return_stage = "scanning"
    m.start()
    m.finished()
    time.sleep(0.2)
    assert not fired.is_set()


def test_timeouts_need_a_callback():
    with pytest.raises(ValueError, match="on_timeout"):
        build_machine(Model(), timeouts={"scanning": 1.0})
