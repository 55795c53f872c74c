"""The operator at the console: every job is a prompt; yes does it, anything else refuses it."""

import io
import os

import pytest

from drivers.interfaces import DeviceFault, DeviceTimeout, SafetyViolation
from drivers.operator_console import ConsoleOperator


def operator(answers: str):
    out = io.StringIO()
    op = ConsoleOperator("operator", stdin=io.StringIO(answers), stdout=out)
    op.connect()
    return op, out


def test_a_yes_confirms_the_job_and_the_prompt_says_what_to_do():
    op, out = operator("y\n\n")
    assert op.place_plant("inspection") is True
    assert "inspection turntable" in out.getvalue() and "do not touch it" in out.getvalue()
    assert op.place_plant("inspection") is False  # confirmed there before: not carried again
    op.close()


@pytest.mark.parametrize("answers,match", [("n\n", "answered 'n'"), ("", "input is closed")])
def test_no_or_no_operator_is_a_fault(answers, match):
    op, _ = operator(answers)
    with pytest.raises(DeviceFault, match=match):
        op.mount_board()


def test_no_answer_in_time_is_a_timeout():
    r, w = os.pipe()
    try:
        op = ConsoleOperator("operator", stdin=os.fdopen(r), stdout=io.StringIO())
        op.connect()
        with pytest.raises(DeviceTimeout, match="no answer from the operator within 0 s"):
            op.remove_board(timeout=0.05)
    finally:
        os.close(w)


def test_an_interlock_refuses_before_anyone_is_asked():
    op, out = operator("y\n")
    op.add_interlock(lambda: "the arm is moving")
    with pytest.raises(SafetyViolation, match="the arm is moving"):
        op.place_plant("scan")
    assert out.getvalue() == ""
    with pytest.raises(ValueError, match="no site 'garden'"):
        op.place_plant("garden")
