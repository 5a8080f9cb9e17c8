"""The plant's command gate: validation, zero-order hold and the watchdog (pure, no physics).

A command answers one joint-state sample (``state_stamp_ns``) and holds until the next
valid one (zero-order hold). The gate rejects what a robot's drive would refuse and counts
it by reason; when no valid command has arrived for ``watchdog_s`` of simulation time it
outputs zero speeds (the drives' safe stop) until the next valid command.

All times are integer nanoseconds of simulation time (the node converts wall-anchored
stamps before calling in).
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

__all__ = ["Command", "CommandGate", "REJECT_REASONS"]

# reason -> what it means (the diagnostics keys)
REJECT_REASONS: dict[str, str] = {
    "length": "base_twist must have 3 and joint_velocities 7 entries",
    "not_finite": "a NaN or infinite entry",
    "stale": "state_stamp not newer than the last applied command's, or older than max_command_age_s",
    "future": "state_stamp later than the plant's current time",
    "too_old": "header stamp older than max_command_age_s",
    "not_awaited": "lockstep: state_stamp is not the control instant being awaited",
}


@dataclass(frozen=True)
class Command:
    """One planner command, as the plant sees it (times in sim ns)."""

    stamp_ns: int                 # header.stamp: when the planner sent it
    state_stamp_ns: int           # stamp of the joint state it answers
    base_twist: tuple[float, ...]  # u = (u1 fwd m/s, u2 left m/s, u3 yaw rad/s) in base_link, eq. (1)
    joint_velocities: tuple[float, ...]  # qdot_rad_s, wam_j1..wam_j7
    fallback: bool = False        # the planner's own safe command (solver failed)


@dataclass
class CommandGate:
    """Validates commands, holds the last valid one, and trips the watchdog on silence."""

    n_joints: int
    watchdog_ns: int
    max_age_ns: int               # a command whose state_stamp or header stamp is older is refused
    last_applied: Command | None = None
    last_applied_at_ns: int | None = None   # sim time the held command was accepted
    rejected: Counter = field(default_factory=Counter)
    accepted: int = 0
    fallbacks: int = 0
    watchdog_trips: int = 0
    watchdog_active: bool = False            # True while zero speeds are forced after silence
    last_trip_ns: int | None = None          # sim time of the step at which it last fired
    events: list[tuple[str, int]] = field(default_factory=list)  # what happened, for the node: ("watchdog", t_ns)
    new_rejections: Counter = field(default_factory=Counter)      # by reason, since take_rejections()

    def submit(self, cmd: Command, now_ns: int, awaited_state_ns: int | None = None) -> str | None:
        """Accept ``cmd`` at sim time ``now_ns`` or return the reason (a key of REJECT_REASONS).

        ``awaited_state_ns`` (lockstep): only a command answering that instant is accepted.
        """
        reason = self._check(cmd, now_ns, awaited_state_ns)
        if reason is not None:
            self.rejected[reason] += 1
            self.new_rejections[reason] += 1
            return reason
        self.last_applied, self.last_applied_at_ns = cmd, now_ns
        self.accepted += 1
        self.fallbacks += int(cmd.fallback)
        self.watchdog_active = False
        return None

    def _check(self, cmd: Command, now_ns: int, awaited_state_ns: int | None) -> str | None:
        if len(cmd.base_twist) != 3 or len(cmd.joint_velocities) != self.n_joints:
            return "length"
        if not all(math.isfinite(v) for v in (*cmd.base_twist, *cmd.joint_velocities)):
            return "not_finite"
        if self.last_applied is not None and cmd.state_stamp_ns <= self.last_applied.state_stamp_ns:
            return "stale"
        if cmd.state_stamp_ns > now_ns:
            return "future"
        # The state it answers is what makes a command stale, whatever its header says: a planner
        # frozen mid-solve stamps its answer fresh on waking. (Lockstep: the plant waits at the
        # awaited instant, so an answer to it is 0 s old however long the solve took.)
        if now_ns - cmd.state_stamp_ns > self.max_age_ns:
            return "stale"
        if now_ns - cmd.stamp_ns > self.max_age_ns:
            return "too_old"
        if awaited_state_ns is not None and cmd.state_stamp_ns != awaited_state_ns:
            return "not_awaited"
        return None

    def hold(self, now_ns: int) -> Command | None:
        """The command to follow at ``now_ns`` (zero-order hold), or None: stop every motor
        (no command yet, or the watchdog: none valid for longer than ``watchdog_ns``)."""
        if self.last_applied is None or self.last_applied_at_ns is None:  # (set together in submit)
            return None
        if now_ns - self.last_applied_at_ns > self.watchdog_ns:
            if not self.watchdog_active:
                self.watchdog_active = True
                self.watchdog_trips += 1
                self.last_trip_ns = now_ns
                self.events.append(("watchdog", now_ns))
            return None
        return self.last_applied

    def take_events(self) -> list[tuple[str, int]]:
        """What happened since the last call (the node announces it), oldest first."""
        out, self.events = self.events, []
        return out

    def take_rejections(self) -> Counter:
        """The commands rejected since the last call, by reason (the node reports them once)."""
        out, self.new_rejections = self.new_rejections, Counter()
        return out

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())
