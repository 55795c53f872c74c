"""The operator at a console: the real :class:`~drivers.interfaces.OperatorHandoff`.

Each job is a prompt on the console; the operator does it and answers ``y`` (or just Enter).
``n`` (or anything else) refuses it and the command raises :class:`DeviceFault`; no answer
within the timeout raises :class:`DeviceTimeout`; a closed input (no operator) is a fault too.
The station cannot see the pot, so "already there" is the operator's answer as well.
"""

from __future__ import annotations

import select
import sys

from drivers.interfaces import DeviceFault, DeviceState, DeviceTimeout, OperatorHandoff

YES = ("", "y", "yes")
SITE_WORDS = {"scan": "the scan turntable (in the lightbox)",
              "inspection": "the inspection turntable (beside the arm)"}


class ConsoleOperator(OperatorHandoff):
    def __init__(self, name: str, *, stdin=None, stdout=None):
        super().__init__(name)
        self._in, self._out = stdin, stdout
        self._state = DeviceState.DISCONNECTED
        self.site: str | None = None  # where the operator last confirmed the pot

    def _open(self) -> None:
        self._in = self._in or sys.stdin
        self._out = self._out or sys.stderr
        self._state = DeviceState.READY

    def _close(self) -> None:
        self._state = DeviceState.DISCONNECTED

    def state(self) -> DeviceState:
        return self._state

    def _ask(self, job: str, question: str, timeout: float) -> None:
        self._require_connected()
        self._check_interlocks(job)
        print(f"\n[operator] {question} [Y/n] ", end="", file=self._out, flush=True)
        try:
            ready, _, _ = select.select([self._in], [], [], timeout)
        except (ValueError, OSError, TypeError):  # not a selectable stream: block on it
            ready = [self._in]
        if not ready:
            raise DeviceTimeout(self.name, f"{job}: no answer from the operator within "
                                           f"{timeout:.0f} s")
        line = self._in.readline()
        if line == "":
            raise DeviceFault(self.name, f"{job}: the console input is closed (no operator)")
        if line.strip().lower() not in YES:
            raise DeviceFault(self.name, f"{job}: the operator answered {line.strip()!r}, "
                                         f"not yes; the job is not done")

    def place_plant(self, site: str, timeout: float = 600.0) -> bool:
        if site not in self.SITES:
            raise ValueError(f"{self.name}: no site {site!r}; sites are {', '.join(self.SITES)}")
        self._ask("place_plant", f"Put the pot on {SITE_WORDS[site]}, marker ring visible. If it "
                                 f"stands there already, do not touch it. Done?", timeout)
        moved = self.site != site
        self.site = site
        return moved

    def mount_board(self, timeout: float = 600.0) -> None:
        self._ask("mount_board", "Clamp the hand-eye calibration board on the arm's flange "
                                 "(printed side out). Done?", timeout)

    def remove_board(self, timeout: float = 600.0) -> None:
        self._ask("remove_board", "Take the calibration board off the flange. Done?", timeout)
