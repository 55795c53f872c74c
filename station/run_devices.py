"""The run's door to the devices: every command journaled, interlocks installed, e-stop at once.

Stages never call a device directly; they go through :class:`DeviceBus.call`, which writes the
command to the journal before it leaves and its result (or typed error) after, refuses
everything once the e-stop is pressed, and caps each command's timeout by what is left of the
state's time.  :meth:`DeviceBus.e_stop` may be called from any thread: it stops every moving
device immediately, without waiting for the command in flight.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from drivers.interfaces import Arm, DeviceError, SafetyViolation, Turntable
from station.journal import Journal
from station.station_file import StationDevices

SAFE_POSE_TOL_RAD = np.deg2rad(2.0)


class DeviceBus:
    def __init__(self, devices: StationDevices, journal: Journal,
                 park_q: np.ndarray | None = None):
        self.devices = devices
        self.journal = journal
        self.estopped = threading.Event()
        self.deadline: float | None = None  # monotonic time the current state must end by
        self.state = "idle"  # for the journal: which state issued a command
        self.leaf = None  # … and for which leaf (inspecting)
        self.commands = 0
        self._park_q = None if park_q is None else np.asarray(park_q, dtype=np.float64)
        self._install_interlocks()

    # ---- safety ------------------------------------------------------------------------
    def _install_interlocks(self) -> None:
        """The inspection turntable turns only with the tool parked; the arm moves only with
        the turntable still.  They live in the drivers, so no caller can bypass them."""
        tt, arm = self.devices.inspection_turntable, self.devices.arm
        op = getattr(self.devices, "operator", None)
        if op is not None:  # hands in the cell: nothing may move meanwhile
            op.add_interlock(self.plates_moving)
        if arm is None:
            return
        if self._park_q is None:
            # no park pose in the station file: the pose the run found the arm in is its safe one
            self._park_q = np.asarray(arm.joint_positions(), dtype=np.float64)
            self.journal.append("note", text="no inspection.arm.park_deg in the station file; "
                                             "the arm's pose at connect is taken as its safe pose",
                                q=self._park_q)
        tt.add_interlock(self.tool_not_parked)
        arm.add_interlock(self.turntable_moving)
        if op is not None:
            op.add_interlock(self.tool_not_parked)

    @property
    def park_q(self) -> np.ndarray | None:
        """The arm's safe pose (URDF order, rad): the station file's, or the pose at connect."""
        return None if self._park_q is None else self._park_q.copy()

    def tool_not_parked(self) -> str | None:
        arm = self.devices.arm
        if arm is None:
            return None
        dq = np.abs(np.asarray(arm.joint_positions()) - self._park_q)
        if np.max(dq) > SAFE_POSE_TOL_RAD:
            return (f"the tool is not at its safe pose (joint {int(np.argmax(dq)) + 1} is "
                    f"{np.rad2deg(np.max(dq)):.1f}° from park)")
        return None

    def plates_moving(self) -> str | None:
        for tt in (self.devices.scan_turntable, self.devices.inspection_turntable):
            if tt.status().moving:
                return f"{tt.name} is moving"
        return None

    def turntable_moving(self) -> str | None:
        st = self.devices.inspection_turntable.status()
        return "the inspection turntable is moving" if st.moving else None

    def e_stop(self, reason: str) -> list[str]:
        """Stop every moving device now (any thread); refuse all commands from here on."""
        self.estopped.set()
        stopped = []
        for d in self.devices.all():
            if isinstance(d, Turntable | Arm):
                try:
                    d.stop()
                    stopped.append(d.name)
                except Exception as e:  # noqa: BLE001 — an e-stop must reach every device
                    self.journal.append("note", text=f"stop() of {d.name} raised: {e!r}")
        self.journal.append("e_stop", reason=reason, stopped=stopped)
        return stopped

    # ---- commands ----------------------------------------------------------------------
    def timeout(self, wanted: float) -> float:
        """``wanted``, capped by what is left of the current state's time."""
        if self.deadline is None:
            return wanted
        left = self.deadline - time.monotonic()
        return max(0.001, min(wanted, left))

    def call(self, device, command: str, *args, meta: dict | None = None, **kwargs):
        """Run ``device.command(*args, **kwargs)`` with the journal around it.

        ``meta`` (say, the stop) goes into the command's journal record, not to the device.
        """
        name = getattr(device, "name", str(device))
        if self.estopped.is_set():
            raise SafetyViolation(name, f"{command} refused: the station is e-stopped")
        self.commands += 1
        meta = dict(meta or {})
        if self.leaf is not None and self.state.startswith("inspecting"):
            meta.setdefault("leaf", str(self.leaf))
        self.journal.append("command", state=self.state, device=name, command=command,
                            args=[_short(a) for a in args],
                            kwargs={k: _short(v) for k, v in kwargs.items()}, **meta)
        t0 = time.monotonic()
        try:
            result = getattr(device, command)(*args, **kwargs)
        except DeviceError as e:
            self.journal.append("command_error", device=name, command=command,
                                error=type(e).__name__, message=str(e),
                                s=round(time.monotonic() - t0, 4))
            raise
        self.journal.append("command_done", device=name, command=command,
                            result=_short(result), s=round(time.monotonic() - t0, 4))
        return result


def _short(v):
    """What of a command argument or result goes into the journal (not whole images)."""
    if isinstance(v, float | int | str | bool) or v is None:
        return v
    if isinstance(v, np.ndarray):
        return v.tolist() if v.size <= 16 else f"array{tuple(v.shape)}"
    if isinstance(v, tuple | list):
        return [_short(x) for x in v] if len(v) <= 16 else f"{type(v).__name__}[{len(v)}]"
    return type(v).__name__
