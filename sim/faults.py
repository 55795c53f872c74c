"""Fault injection for simulated devices: timeouts, fault replies and garbage answers.

Tests and dry runs arm a :class:`FaultPlan` to prove that every fault ends in a clear, typed
error and loses nothing.  Twins call :meth:`FaultPlan.check` at the start of each command.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.interfaces import DeviceFault, DeviceTimeout

KINDS = ("timeout", "fault", "garbage")


@dataclass
class _Armed:
    device: str
    command: str  # a command name, or "*" for any
    kind: str
    remaining: int


class FaultPlan:
    def __init__(self):
        self._armed: list[_Armed] = []
        self.fired: list[tuple[str, str, str]] = []

    def inject(self, device: str, kind: str, command: str = "*", count: int = 1) -> None:
        """Make the next ``count`` matching commands of ``device`` fail with ``kind``."""
        if kind not in KINDS:
            raise ValueError(f"unknown fault kind {kind!r}; expected one of {', '.join(KINDS)}")
        if count < 1:
            raise ValueError(f"fault count must be ≥ 1, got {count}")
        self._armed.append(_Armed(device, command, kind, count))

    def clear(self) -> None:
        self._armed.clear()

    def check(self, device: str, command: str, timeout: float | None = None) -> None:
        for a in self._armed:
            if a.device == device and a.command in ("*", command) and a.remaining > 0:
                a.remaining -= 1
                self.fired.append((device, command, a.kind))
                if a.kind == "timeout":
                    raise DeviceTimeout(device, f"{command}: no answer within {timeout or 0:.1f} s")
                if a.kind == "fault":
                    raise DeviceFault(device, f"{command}: device reported a fault")
                raise DeviceFault(device, f"{command}: unparseable reply b'\\x00\\xffHun?\\x13'")
