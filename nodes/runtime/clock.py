"""Clocks: what "now" means for a node, in integer nanoseconds.

- :class:`WallClock` (realtime timing): the system clock.
- :class:`SimClock` (lockstep timing): the latest ``clock`` sample the node received; None
  until the first one arrives, and timers do not fire before it.
- :class:`ManualClock`: set by its owner (the plant, which publishes ``clock``; tests).
"""
from __future__ import annotations

import time


class Clock:
    """``now_ns()`` -> int, or None while the time is not known yet."""

    kind = "abstract"

    def now_ns(self) -> int | None:
        raise NotImplementedError


class WallClock(Clock):
    kind = "wall"

    def now_ns(self) -> int:
        return time.time_ns()


class ManualClock(Clock):
    kind = "manual"

    def __init__(self, start_ns: int | None = None) -> None:
        self._now = start_ns

    def set(self, now_ns: int) -> None:
        self._now = int(now_ns)

    def now_ns(self) -> int | None:
        return self._now


class SimClock(ManualClock):
    """Simulation time from the ``clock`` topic: the node runtime feeds every accepted sample."""

    kind = "sim"

    def observe(self, clock_ns: int) -> None:
        if self._now is None or clock_ns > self._now:
            self._now = int(clock_ns)
