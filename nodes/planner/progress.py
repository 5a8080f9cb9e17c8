"""Progress supervision: does the robot get closer to its goal, and what to do when it does not (pure).

The planner feeds :class:`ProgressSupervisor` one :class:`ProgressSample` a control period (the
errors of its own feedback: |p - p_r| and E^theta = 3 - tr(R R_r^T), eq. 16, whether the solve
succeeded and why not, the measured end-effector pose) and gets back what happened, as
:class:`ProgressEvent` values (never counters to diff):

- ``stuck``: no *progress* for ``stuck_after_s`` while every solve (``failing_fraction`` of
  them) fails or while the robot is at rest away from the goal, or for
  ``stuck_moving_after_s`` while it moves without getting closer. Progress: an error that is
  not yet within its convergence threshold reaches a new best at least ``min_improvement_rel``
  below its best when the window started (relative, so slow exponential approaches count:
  5 % in 15 s allows a time constant of up to about 5 minutes), or, for the position, at
  least ``min_improvement_m`` below (a slow approach from far away), or both errors are
  within their thresholds (the convergence hold is running). The event asks for a recovery: the
  NMPC is re-seeded cold (``Nmpc.reset()``: the next solve starts from a new first guess:
  the measured state repeated, with the half-turn seed where it applies, instead of the
  warm start that led here), and ``recovery_s`` of simulated time is given to it;
- ``recovered``: during the recovery an error made progress against the bests at the stuck
  event: back to normal supervision (``max_recoveries`` a goal);
- ``gave_up``: the recovery made no progress within ``recovery_s`` (or none is left): once a
  goal, with the closest errors reached and why; from then on :meth:`ProgressSupervisor.holds`
  is True for that goal and the planner holds the robot at rest (zero commands each period)
  until a new goal.

A new goal (``goal_version``) starts the supervision afresh; once the planner reports
convergence for a goal nothing more is said about it. Times are the samples' stamps
(simulation time in lockstep), so the same stream gives the same events.
"""
from __future__ import annotations

import collections
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from mmpc.errors import ConfigError
from mmpc.model.pose import rotation_angle

__all__ = ["HELD_STATUS", "HELD_TEXT", "ProgressParams", "ProgressSample", "ProgressEvent", "ProgressSupervisor", "Phase"]

NS_PER_S = 1_000_000_000
#: ``SolverStats.status`` of a period answered with the zero command without a solve: the
#: planner gave up on the goal and holds the robot at rest (negative: no backend's status).
HELD_STATUS = -1
HELD_TEXT = "not solved: gave up on this goal, holding the robot at rest (zero command)"
Phase = Literal["progressing", "recovering", "gave_up", "converged", "off"]


@dataclass(frozen=True)
class ProgressParams:
    """When the planner says it is stuck, how it tries to recover, and when it gives up (times: simulated s)."""

    enabled: bool = True
    stuck_after_s: float = 15.0         # no progress this long while every solve fails or at rest -> stuck
    stuck_moving_after_s: float = 45.0  # no progress this long while the robot moves -> stuck too
    min_improvement_rel: float = 0.05   # progress: an error's new best at least this fraction below the old,
    min_improvement_m: float = 0.002    # or the position error's at least this far below (slow long approaches)
    failing_fraction: float = 0.9       # "every solve failing": at least this fraction of the window's solves
    rest_window_s: float = 3.0          # at rest: the end effector moved less than these over this window
    rest_position_m: float = 0.005      # (the base dithers a few mm/s under noisy localisation)
    rest_rotation_rad: float = 0.01
    recovery_s: float = 15.0            # time a recovery (NMPC re-seeded cold) has to make progress
    max_recoveries: int = 1             # recoveries a goal; when none is left, stuck -> gave_up at once

    def __post_init__(self) -> None:
        for name in ("stuck_after_s", "stuck_moving_after_s", "min_improvement_m", "rest_window_s", "rest_position_m",
                     "rest_rotation_rad", "recovery_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"planner param 'progress.{name}': expected a number > 0, got {v!r}")
        if self.stuck_moving_after_s < self.stuck_after_s:
            raise ConfigError(f"planner param 'progress.stuck_moving_after_s': expected >= stuck_after_s "
                              f"({self.stuck_after_s:g} s), got {self.stuck_moving_after_s!r}")
        for name in ("min_improvement_rel", "failing_fraction"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 < v <= 1.0):
                raise ConfigError(f"planner param 'progress.{name}': expected a fraction in (0, 1], got {v!r}")
        if not (isinstance(self.max_recoveries, int) and self.max_recoveries >= 0):
            raise ConfigError(f"planner param 'progress.max_recoveries': expected an integer >= 0, "
                              f"got {self.max_recoveries!r}")


@dataclass(frozen=True)
class ProgressSample:
    """One control period as the supervisor sees it (the planner's measured state, after the solve)."""

    stamp_ns: int                 # the state's stamp
    position_error_m: float       # |p - p_r|
    orientation_error: float      # E^theta = 3 - tr(R R_r^T), eq. (16)
    solve_ok: bool                # the command is the solve's own (no fallback)
    status_text: str              # why not, when it failed
    p_world_ee: np.ndarray        # (3,) m, measured
    R_world_ee: np.ndarray        # (3, 3), measured
    goal_version: int
    converged: bool               # the planner's convergence (thresholds held for hold_s)


@dataclass(frozen=True)
class ProgressEvent:
    """What happened; ``reseed``: the planner must re-seed the NMPC now (the recovery)."""

    kind: Literal["stuck", "recovered", "gave_up"]
    stamp_ns: int
    reason: str                   # one line: why stuck / how it recovered / why it gave up
    position_error_m: float       # now
    orientation_error: float
    closest_position_error_m: float   # the bests reached for this goal
    closest_orientation_error: float
    goal_version: int
    reseed: bool = False

    def detail(self, t0_ns: int = 0) -> str:
        """The ``events`` text after the word: ``t=.. <errors> goal=.. reason=<free text>`` (t from ``t0_ns``)."""
        closest = (f" closest_position_error_m={self.closest_position_error_m:.4g}"
                   f" closest_orientation_error={self.closest_orientation_error:.3g}" if self.kind == "gave_up" else "")
        return (f"t={(self.stamp_ns - t0_ns) * 1e-9:.3f}s position_error_m={self.position_error_m:.4g} "
                f"orientation_error={self.orientation_error:.3g}{closest} goal={self.goal_version} reason={self.reason}")


@dataclass
class _Window:
    """What happened since the last progress (or since the recovery started)."""

    start_ns: int
    best_p_m: float               # the bests when it started: progress is measured against them
    best_E: float
    failures: Counter = field(default_factory=Counter)
    solves: int = 0


class ProgressSupervisor:
    """Watches the errors of one goal after another; :meth:`update` once a control period."""

    def __init__(self, params: ProgressParams, position_threshold_m: float, orientation_threshold: float) -> None:
        self.params = params
        self.position_threshold_m = float(position_threshold_m)
        self.orientation_threshold = float(orientation_threshold)
        self._stuck_ns = round(params.stuck_after_s * NS_PER_S)
        self._stuck_moving_ns = round(params.stuck_moving_after_s * NS_PER_S)
        self._recovery_ns = round(params.recovery_s * NS_PER_S)
        self._rest_ns = round(params.rest_window_s * NS_PER_S)
        self._goal_version: int | None = None
        self.phase: Phase = "progressing" if params.enabled else "off"
        self.reason = ""              # the last stuck / gave-up reason
        self.recoveries = 0           # this goal's
        self.best_p_m = math.inf      # this goal's closest
        self.best_E = math.inf
        self.last: ProgressSample | None = None
        self._window: _Window | None = None
        self._recovery_start_ns: int | None = None
        self._poses: collections.deque[tuple[int, np.ndarray, np.ndarray]] = collections.deque()

    # ------------------------------------------------------------------ queries
    @property
    def holding(self) -> bool:
        """Gave up on the goal it last saw: the robot is to be held at rest (zero commands)."""
        return self.phase == "gave_up"

    def holds(self, goal_version: int) -> bool:
        """Gave up on goal ``goal_version`` (a newer goal is pursued again)."""
        return self.phase == "gave_up" and goal_version == self._goal_version

    def since_progress_s(self) -> float:
        """Simulated time since the last progress (or since the recovery started), s."""
        if self._window is None or self.last is None:
            return 0.0
        return (self.last.stamp_ns - self._window.start_ns) * 1e-9

    def recovery_left_s(self) -> float:
        if self.phase != "recovering" or self._recovery_start_ns is None or self.last is None:
            return 0.0
        return max(0.0, (self._recovery_start_ns + self._recovery_ns - self.last.stamp_ns) * 1e-9)

    def summary(self) -> dict[str, str]:
        """Figures for the planner's ``progress`` status."""
        w = self._window
        out = {"phase": self.phase, "best_position_error_m": f"{self.best_p_m:.4g}",
               "best_orientation_error": f"{self.best_E:.3g}", "since_progress_s": f"{self.since_progress_s():.2f}",
               "stuck_after_s": f"{self.params.stuck_after_s:g}", "recoveries": str(self.recoveries)}
        if w is not None and w.failures:
            out["failed_solves_in_window"] = f"{sum(w.failures.values())} of {w.solves}"
        if self.phase == "recovering":
            out["recovery_left_s"] = f"{self.recovery_left_s():.2f}"
        return out

    # ------------------------------------------------------------------ the step
    def update(self, s: ProgressSample) -> list[ProgressEvent]:
        """One period: the events it caused (usually none)."""
        if not self.params.enabled:
            return []
        if s.goal_version != self._goal_version:
            self._start_goal(s)
        self.last = s
        if self.phase in ("converged", "gave_up"):
            return []
        if s.converged:
            self.phase = "converged"
            return []
        e_p, e_E = float(s.position_error_m), float(s.orientation_error)
        if not (math.isfinite(e_p) and math.isfinite(e_E)):
            return []
        self.best_p_m, self.best_E = min(self.best_p_m, e_p), min(self.best_E, e_E)
        self._remember_pose(s)
        if self._window is None:
            self._window = _Window(s.stamp_ns, e_p, e_E)
        w = self._window
        w.solves += 1
        if not s.solve_ok:
            w.failures[s.status_text or "failed"] += 1
        if self._progress(w, e_p, e_E):
            events = []
            if self.phase == "recovering":
                events.append(self._event("recovered", s, f"progress again after the NMPC's cold re-seed "
                                                          f"({self.since_progress_s():.1f} s into the recovery)"))
                self.phase = "progressing"
                self._recovery_start_ns = None
            self._window = _Window(s.stamp_ns, self.best_p_m, self.best_E)
            return events
        if self.phase == "recovering":
            assert self._recovery_start_ns is not None  # set when the recovery began
            if s.stamp_ns - self._recovery_start_ns >= self._recovery_ns:
                return [self._give_up(s, f"{self.reason}; the recovery (NMPC re-seeded cold) made no progress "
                                         f"in {self.params.recovery_s:g} s")]
            return []
        reason = self._stuck_reason(w, s)
        if reason is None:
            return []
        self.reason = reason
        if self.recoveries >= self.params.max_recoveries:
            stuck = self._event("stuck", s, reason)
            tried = f"{self.recoveries} recover{'y' if self.recoveries == 1 else 'ies'} already tried"
            return [stuck, self._give_up(s, f"{reason}; no recovery left ({tried})")]
        self.recoveries += 1
        self.phase = "recovering"
        self._recovery_start_ns = s.stamp_ns
        self._window = _Window(s.stamp_ns, self.best_p_m, self.best_E)
        return [self._event("stuck", s, reason, reseed=True)]

    # ------------------------------------------------------------------ rules
    def _start_goal(self, s: ProgressSample) -> None:
        self._goal_version = s.goal_version
        self.phase = "progressing"
        self.reason = ""
        self.recoveries = 0
        self.best_p_m = self.best_E = math.inf
        self._window = None
        self._recovery_start_ns = None
        self._poses.clear()

    def _progress(self, w: _Window, e_p: float, e_E: float) -> bool:
        """Both errors within their thresholds, or one not yet within its threshold got better by the margin."""
        if e_p < self.position_threshold_m and e_E < self.orientation_threshold:
            return True
        keep = 1.0 - self.params.min_improvement_rel
        position = w.best_p_m >= self.position_threshold_m and (
            e_p <= keep * w.best_p_m or e_p <= w.best_p_m - self.params.min_improvement_m)
        orientation = w.best_E >= self.orientation_threshold and e_E <= keep * w.best_E
        return position or orientation

    def _stuck_reason(self, w: _Window, s: ProgressSample) -> str | None:
        waited_ns = s.stamp_ns - w.start_ns
        if waited_ns < self._stuck_ns:
            return None
        failed = sum(w.failures.values())
        if w.solves and failed >= self.params.failing_fraction * w.solves:
            counted = ", ".join(f"{n} x '{text}'" for text, n in w.failures.most_common())
            head = "every solve failing" if failed == w.solves else f"{failed} of {w.solves} solves failing"
            return f"{head} for {waited_ns * 1e-9:.1f} s: {counted}"
        far = f"{s.position_error_m * 1e3:.1f} mm / E^theta {s.orientation_error:.3g} from the goal"
        if self._at_rest(s.stamp_ns):
            return f"at rest {far} (no progress for {waited_ns * 1e-9:.1f} s)"
        if waited_ns >= self._stuck_moving_ns:
            return f"moving without getting closer for {waited_ns * 1e-9:.1f} s, {far}"
        return None

    def _remember_pose(self, s: ProgressSample) -> None:
        self._poses.append((s.stamp_ns, np.asarray(s.p_world_ee, float), np.asarray(s.R_world_ee, float)))
        while self._poses and self._poses[0][0] < s.stamp_ns - self._rest_ns:
            self._poses.popleft()

    def _at_rest(self, now_ns: int) -> bool:
        """The measured end effector stayed within rest_position_m / rest_rotation_rad over the rest window."""
        if not self._poses or now_ns - self._poses[0][0] < self._rest_ns * 0.9:
            return False
        _, p_last, R_last = self._poses[-1]
        return all(float(np.linalg.norm(p - p_last)) < self.params.rest_position_m
                   and rotation_angle(R, R_last) < self.params.rest_rotation_rad for _, p, R in self._poses)

    # ------------------------------------------------------------------ events
    def _event(self, kind, s: ProgressSample, reason: str, reseed: bool = False) -> ProgressEvent:
        return ProgressEvent(kind, s.stamp_ns, reason, float(s.position_error_m), float(s.orientation_error),
                             self.best_p_m, self.best_E, s.goal_version, reseed)

    def _give_up(self, s: ProgressSample, reason: str) -> ProgressEvent:
        self.phase = "gave_up"
        self.reason = reason
        self._recovery_start_ns = None
        return self._event("gave_up", s, reason)
