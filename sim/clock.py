"""The simulator's clock: simulated seconds, optionally paced to the wall clock.

Devices advance it by the time their motion or exposure would take, so a simulated run
reports realistic durations without waiting for them (unless ``realtime`` asks it to).
"""

from __future__ import annotations

import time


class SimClock:
    def __init__(self, realtime: bool = False, start: float = 0.0):
        self.realtime = realtime
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def advance(self, dt: float) -> float:
        if dt < 0:
            raise ValueError(f"time cannot run backwards (dt={dt})")
        if self.realtime and dt > 0:
            time.sleep(dt)
        self._t += dt
        return self._t
