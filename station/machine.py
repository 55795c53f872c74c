"""The station's hierarchical state machine (``transitions``' HierarchicalMachine).

It says which state may follow which, under which operator event, and which state has which
timeout; the work done in each state lives in :mod:`station.run`.  Stages are top-level
states whose children are the steps of that stage (turn → capture per stop, the leaf loop).
Faults, pause and e-stop return to a *stage*, never into the middle of one: every stage
recomputes its next unit of work from what is on disk, which is what makes resume exact.

:func:`mermaid` draws the machine the code builds; ``docs/state-machine.md`` holds that
drawing and a test regenerates it and compares.
"""

from __future__ import annotations

import re
from functools import partial

from transitions.extensions import HierarchicalGraphMachine, LockedHierarchicalGraphMachine
from transitions.extensions.nesting import NestedState
from transitions.extensions.states import Timeout

# Stage → its steps, in the order a run goes through them.
STAGES: dict[str, list[str]] = {
    "calibrating": ["rotating", "capturing", "solving"],
    "scanning": ["rotating", "capturing"],
    "reconstructing": [],
    "modeling": [],
    # the operator carries the pot over; the camera in the robot base; the plant on the plate
    "registering": ["transferring", "hand_eye", "locating"],
    "inspecting": ["selecting", "aligning", "positioning", "manipulating", "capturing",
                   "verifying", "retracting"],
    "annotating": [],
}
STAGE_ORDER = list(STAGES)
OTHER = ["idle", "done", "fault", "paused", "aborted", "e_stopped"]
TERMINAL = ("done", "aborted", "e_stopped")
OPERATOR_EVENTS = ("start", "pause", "resume", "abort", "e_stop", "skip_leaf", "retry")

# The inspection leaf loop: (trigger, from step, to step).
LEAF_LOOP = [
    ("selected", "selecting", "aligning"),
    # a leaf taken up after a kill: its last capture is on disk but was not verified yet
    ("recheck", "selecting", "verifying"),
    # no plan reaches it (skipped with the reason), or its attempts are all on disk already
    ("concluded", "selecting", "retracting"),
    ("aligned", "aligning", "positioning"),
    ("positioned", "positioning", "manipulating"),
    ("manipulated", "manipulating", "capturing"),
    ("captured", "capturing", "verifying"),
    ("verified", "verifying", "retracting"),
    # coverage short and attempts left: let go of the leaf, park, align again for the new π
    ("reattempt", "verifying", "retracting"),
    ("realign", "retracting", "aligning"),
    ("retracted", "retracting", "selecting"),
]
SEP = "."


class StationState(Timeout, NestedState):
    """A state with an optional timeout; '.' separates stage and step (``scanning.rotating``)."""

    separator = SEP


class _Machine(HierarchicalGraphMachine):
    state_cls = StationState


class _LockedMachine(LockedHierarchicalGraphMachine):
    state_cls = StationState


def leaf_states() -> list[str]:
    """Every state the machine can be in, by its full name."""
    out = list(OTHER[:1])
    for stage, steps in STAGES.items():
        out += [f"{stage}{SEP}{s}" for s in steps] or [stage]
    return out + OTHER[1:]


def _states(timeouts: dict[str, float], on_timeout) -> list:
    states: list = ["idle"]
    for stage, steps in STAGES.items():
        st: dict = {"name": stage}
        if steps:
            st["children"] = [_step(stage, s, timeouts, on_timeout) for s in steps]
            st["initial"] = steps[0]
        t = timeouts.get(stage, 0)
        if t:
            st.update(timeout=t, on_timeout=on_timeout)
        states.append(st)
    return states + OTHER[1:]


def _step(stage: str, step: str, timeouts: dict, on_timeout):
    t = timeouts.get(f"{stage}{SEP}{step}", 0)
    return {"name": step, "timeout": t, "on_timeout": on_timeout} if t else step


def _returns_to(model, stage: str) -> bool:
    return getattr(model, "return_stage", None) == stage


def build_machine(model, *, timeouts: dict[str, float] | None = None, on_timeout=None,
                  locked: bool = True, initial: str = "idle", after_state_change=None):
    """The station machine driving ``model`` (which gets ``state``, triggers and ``is_*``).

    ``model`` must have ``return_stage`` (the stage fault/pause/start return to) and
    ``inspect_enabled`` (bool attribute): guards read them.  ``timeouts`` maps a stage or a
    ``stage.step`` to seconds; ``on_timeout`` is called (from a timer thread) when one expires.
    """
    timeouts = dict(timeouts or {})
    if timeouts and on_timeout is None:
        raise ValueError("timeouts need an on_timeout callback")
    cls = _LockedMachine if locked else _Machine
    m = cls(model=model, states=_states(timeouts, on_timeout), initial=initial,
            auto_transitions=False, ignore_invalid_triggers=True, graph_engine="mermaid",
            show_conditions=True, title="Botany-Bot station",
            after_state_change=after_state_change)
    back = partial(_returns_to, model)

    def to_stage(stage):
        f = partial(back, stage)
        f.__name__ = f"returns_to_{stage}"  # what the diagram prints for the guard
        return f

    # idle → the first stage, or the stage a resumed run continues from
    for stage in STAGE_ORDER:
        m.add_transition("start", "idle", stage, conditions=[to_stage(stage)])

    # within the calibration and scan stages: turn, capture, turn, … (the stage steps decide)
    for stage in ("calibrating", "scanning"):
        m.add_transition("rotated", f"{stage}.rotating", f"{stage}.capturing")
        m.add_transition("captured", f"{stage}.capturing", f"{stage}.rotating")
    m.add_transition("all_captured", "calibrating.rotating", "calibrating.solving")

    # stage → next stage
    m.add_transition("finished", "calibrating", "scanning")
    m.add_transition("finished", "scanning", "reconstructing")
    m.add_transition("finished", "reconstructing", "modeling")
    m.add_transition("finished", "modeling", "registering", conditions=["inspect_enabled"])
    m.add_transition("finished", "modeling", "annotating", unless=["inspect_enabled"])
    m.add_transition("transferred", "registering.transferring", "registering.hand_eye")
    m.add_transition("calibrated", "registering.hand_eye", "registering.locating")
    m.add_transition("finished", "registering.locating", "inspecting")
    m.add_transition("finished", "inspecting.selecting", "annotating")  # no leaf left
    m.add_transition("finished", "annotating", "done")

    for trig, a, b in LEAF_LOOP:
        m.add_transition(trig, f"inspecting.{a}", f"inspecting.{b}")
    m.add_transition("skip_leaf", "inspecting", "inspecting.retracting")
    # unexpected contact (or a leaf that cannot go on): the leaf ends, the arm retracts
    m.add_transition("abandon", "inspecting", "inspecting.retracting")

    # faults, pause, resume, retry, abort, e-stop
    m.add_transition("fail", STAGE_ORDER, "fault")
    m.add_transition("pause", STAGE_ORDER, "paused")
    for stage in STAGE_ORDER:
        m.add_transition("resume", "paused", stage, conditions=[to_stage(stage)])
        m.add_transition("retry", "fault", stage, conditions=[to_stage(stage)])
    m.add_transition("abort", ["idle", *STAGE_ORDER, "fault", "paused"], "aborted")
    m.add_transition("e_stop", ["idle", *STAGE_ORDER, "fault", "paused", "done", "aborted"],
                     "e_stopped")
    return m


class _DiagramModel:
    return_stage = None
    inspect_enabled = True


def mermaid() -> str:
    """The machine as a Mermaid state diagram (what docs/state-machine.md holds)."""
    model = _DiagramModel()
    m = build_machine(model, locked=False)
    text = model.get_graph().draw(None)
    # drop the styling of the current/previous state: the drawing is of the structure
    keep = [ln for ln in text.splitlines()
            if not ln.strip().startswith(("Class ", "classDef "))]
    del m
    # Mermaid ids may not hold dots: scanning.rotating → scanning__rotating (labels keep names)
    return re.sub(r"\b([a-z_]+)\.([a-z_]+)\b", r"\1__\2", "\n".join(keep)).rstrip() + "\n"


DOC_HEADER = """# Station state machine

Generated from `station/machine.py` by `python -m station.machine > docs/state-machine.md`;
`tests/station/test_machine.py` regenerates it and fails when this file is stale.

Stages are the top-level states; their children are the steps.  `fail`, `pause` and
`e_stop` leave from any step of a stage; `retry` (from fault), `resume` (from paused) and
`start` (of a resumed run) return to a *stage*, which recomputes its next unit of work from
what is on disk (the guard `returns_to_<stage>` names which).  Timeouts per stage come from
the recipe (`timeouts_s`); a timeout is a fault.

```mermaid
"""


def document() -> str:
    return DOC_HEADER + mermaid() + "```\n"


if __name__ == "__main__":
    print(document(), end="")
