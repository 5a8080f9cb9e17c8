"""When the planner acts: control instants every tau on the snapshots' stamps, and freshness.

Instants are k tau from the first snapshot acted on; a snapshot at or after the next instant
is due (a little early still counts: less than ``min(EARLY_FRACTION_OF_TAU tau, spacing / 2)``,
spacing being between the last two snapshots, so that a source sampling once a period with
jitter is answered every period while of a 100 Hz stream the snapshot nearest the instant is
taken); missed instants are skipped whole. A due snapshot must be fresh: ``now - stamp <=
max_state_age_s`` (and, where the clocks must agree, not that far in the future).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["Skipped", "Schedule", "EARLY_FRACTION_OF_TAU", "NS_PER_S"]

NS_PER_S = 1_000_000_000
#: A snapshot at most this fraction of tau before a control instant (and less than half the
#: spacing of the snapshots) counts as at the instant: see :meth:`Schedule.due`.
EARLY_FRACTION_OF_TAU = 0.1


@dataclass(frozen=True)
class Skipped:
    """A snapshot the planner did not act on (no command is sent for it)."""

    stamp_ns: int
    kind: Literal["not_due", "stale", "future", "bad_state", "stale_after_solve"]
    reason: str  # one line for diagnostics


class Schedule:
    """The control instants and the freshness rule; plain integers (ns) in and out."""

    def __init__(self, tau_ns: int, max_age_ns: int, *, refuse_future: bool) -> None:
        self.tau_ns = tau_ns
        self.max_age_ns = max_age_ns
        # a state stamped far ahead of "now" means the clocks disagree (realtime); in lockstep it
        # only means the `clock` sample has not arrived yet (no order across topics): not refused
        self.refuse_future = refuse_future
        self.next_instant_ns: int | None = None
        self.last_acted_ns: int | None = None
        self._last_seen_ns: int | None = None  # stamp of the previous snapshot seen
        self._spacing_ns: int | None = None    # between the last two snapshots

    def seen(self, stamp_ns: int) -> None:
        """Every snapshot passes here first (the spacing of the stream)."""
        if self._last_seen_ns is not None and stamp_ns > self._last_seen_ns:
            self._spacing_ns = stamp_ns - self._last_seen_ns
        self._last_seen_ns = stamp_ns

    @property
    def early_tolerance_ns(self) -> int:
        limit = int(EARLY_FRACTION_OF_TAU * self.tau_ns)
        return limit if self._spacing_ns is None else min(limit, self._spacing_ns // 2)

    def due(self, stamp_ns: int) -> bool:
        """Whether a snapshot stamped ``stamp_ns`` is at/after the next control instant."""
        return self.next_instant_ns is None or stamp_ns >= self.next_instant_ns - self.early_tolerance_ns

    def age_problem(self, stamp_ns: int, now_ns: int | None) -> Skipped | None:
        """A ``stale``/``future`` verdict for a snapshot at ``now_ns`` (None if fresh)."""
        if now_ns is None:
            return None  # lockstep before the first clock sample: the snapshot is the newest time known
        age_ns = now_ns - stamp_ns
        if age_ns > self.max_age_ns:
            return Skipped(stamp_ns, "stale", f"state is {age_ns * 1e-9:.3f} s old (> max_state_age_s "
                                              f"{self.max_age_ns * 1e-9:.3f} s): no command sent")
        if self.refuse_future and -age_ns > self.max_age_ns:
            return Skipped(stamp_ns, "future", f"state stamp is {-age_ns * 1e-9:.3f} s ahead of now "
                                               f"(clocks disagree?): no command sent")
        return None

    def advance(self, stamp_ns: int) -> None:
        """The snapshot is acted on: the next instant (missed instants are skipped whole)."""
        if self.next_instant_ns is None:
            self.next_instant_ns = stamp_ns + self.tau_ns
        else:
            behind = stamp_ns - self.next_instant_ns + self.early_tolerance_ns
            self.next_instant_ns += (behind // self.tau_ns + 1) * self.tau_ns
        self.last_acted_ns = stamp_ns

    def stale_at_release(self, stamp_ns: int, now_ns: int | None) -> Skipped | None:
        """Just before a command leaves: its state must still be fresh (a solve frozen by SIGSTOP or
        starved of CPU must not send an answer to a past state). ``now_ns`` None (lockstep): fresh."""
        if now_ns is None or now_ns - stamp_ns <= self.max_age_ns:
            return None
        age_ns = now_ns - stamp_ns
        return Skipped(stamp_ns, "stale_after_solve",
                       f"state was {age_ns * 1e-9:.3f} s old when its solve ended (> max_state_age_s "
                       f"{self.max_age_ns * 1e-9:.3f} s): command dropped")
