"""Progress supervision: does the robot get closer to its goal, and what to do when it does not (pure).

The planner feeds :class:`ProgressSupervisor` one :class:`ProgressSample` a control period (the
errors of its own feedback: |p - p_r| and E^theta = 3 - tr(R R_r^T), eq. 16, whether the solve
succeeded and why not, the measured end-effector pose) and gets back what happened, as
:class:`ProgressEvent` values (never counters to diff):

- ``stuck``: no *progress* for ``stuck_after_s`` while every solve (``failing_fraction`` of
  them) fails or while the robot is at rest away from the goal, or for
  ``stuck_moving_after_s`` while it moves without getting closer; ``slow`` (``slow_projection_s``,
  only while a recovery is left, the same recovery as ``stuck``'s): within ``slow_below_m`` of the
  goal it closes so slowly that at the rate of the last ``slow_window_s`` its position error would
  need more than ``slow_projection_s`` to reach the threshold (goal 39 of random_1.yaml: halving
  every 42 s, 1.25 mm at 180 s). Progress: an error that is
  not yet within its convergence threshold reaches a new best at least ``min_improvement_rel``
  below its best when the window started (relative, so slow exponential approaches count:
  5 % in 15 s allows a time constant of up to about 5 minutes), or, for the position, at
  least ``min_improvement_m`` below (a slow approach from far away), or both errors are
  within their thresholds (the convergence hold is running), or both within the paper's
  thresholds (``mmpc.model.metrics``: 1 mm, E^theta 1e-5; module note below). The event asks
  for a recovery (``recovery``):
  ``posture`` (the default): the planner computes a contact-free IK posture q_ik for the goal
  (:mod:`mmpc.planner.posture`) and, if one is found, :meth:`ProgressSupervisor.start_posture`
  (event ``recovery_posture``) drives the arm toward it with the OCP's posture term on
  (``posture_weight``, the pose terms scaled by ``posture_pose_scale``) until every joint is
  within ``posture_near_rad`` of it or ``posture_drive_s`` has passed (event ``posture_done``:
  the term off, the pose goal alone); then ``recovery_s`` is given to the pose goal. If no
  posture is found (:meth:`ProgressSupervisor.no_posture`), or with ``reseed``: the NMPC is
  re-seeded cold (``Nmpc.reset()``: the next solve starts from a new first guess, the measured
  state repeated, with the half-turn seed where it applies, instead of the warm start that led
  here), and ``recovery_s`` of simulated time is given to it;
- ``recovered``: during the recovery an error made progress against the bests at the stuck
  event: back to normal supervision (``max_recoveries`` a goal); ``recovery_ended``: a recovery
  that a slow approach asked for made none: back to normal supervision, never ``gave_up`` for that;
- ``gave_up``: the recovery made no progress within ``recovery_s`` (or none is left): once a
  goal, with the closest errors reached and why; from then on :meth:`ProgressSupervisor.holds`
  is True for that goal and the planner holds the robot at rest (zero commands each period)
  until a new goal.

The thresholds, decided once: the planner's convergence thresholds (``convergence.*``, half the
paper's on its feedback: the estimator's pose, so that the plant's true error is within the
paper's) decide ``converged``; the paper's own (``mmpc.model.metrics``) bound ``stuck``: a robot
at rest within 1 mm and E^theta 1e-5 of its goal on its feedback is where the paper asks it to
be, not stuck (goal 16 of random_1.yaml came to rest 0.6 mm from its goal, below the paper's
1 mm at the plant too, and was reported ``gave_up``). It keeps being controlled, and converges
or ends at the time limit within the paper's thresholds.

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
from mmpc.model.metrics import ORIENTATION_THRESHOLD, POSITION_THRESHOLD_M
from mmpc.model.pose import rotation_angle

__all__ = ["HELD_STATUS", "HELD_TEXT", "ProgressParams", "ProgressSample", "ProgressEvent", "ProgressSupervisor", "Phase"]

NS_PER_S = 1_000_000_000
#: ``SolverStats.status`` of a period answered with the zero command without a solve: the
#: planner gave up on the goal and holds the robot at rest (negative: no backend's status).
HELD_STATUS = -1
HELD_TEXT = "not solved: gave up on this goal, holding the robot at rest (zero command)"
Phase = Literal["progressing", "posture", "recovering", "gave_up", "converged", "off"]
Recovery = Literal["posture", "reseed"]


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
    recovery_s: float = 15.0            # time a recovery has to make progress (after the posture drive, if any)
    max_recoveries: int = 1             # recoveries a goal; when none is left, stuck -> gave_up at once
    recovery: Recovery = "posture"      # "posture": drive to a contact-free IK posture; "reseed": NMPC re-seeded cold
    posture_seeds: int = 5              # IK starts of the fixed seeded set, after the measured configuration
    posture_rng_seed: int = 0
    posture_max_iter: int = 150         # IPOPT iterations an IK start
    posture_budget_s: float = 2.0       # realtime: wall time after which the IK tries no further start
    posture_weight: float = 5.0         # w_q of the OCP's posture term during the drive (1 / rad^2)
    posture_pose_scale: float = 1.0     # the pose terms of (13) scaled by this during the drive (1: kept)
    posture_near_rad: float = 0.05      # the drive ends when every joint is this close to q_ik ...
    posture_drive_s: float = 30.0       # ... or after this long
    slow_window_s: float = 30.0         # "closing too slowly" (a recovery, never gave_up): the position error's
    slow_projection_s: float | None = 90.0   # rate over this window would need more than this to its threshold,
    slow_below_m: float = 0.02          # within this of the goal (the last creeping centimetres; None above: off)

    def __post_init__(self) -> None:
        for name in ("stuck_after_s", "stuck_moving_after_s", "min_improvement_m", "rest_window_s", "rest_position_m",
                     "rest_rotation_rad", "recovery_s", "posture_weight", "posture_near_rad", "posture_drive_s", "posture_budget_s",
                     "slow_window_s", "slow_below_m"):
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
        for name in ("max_recoveries", "posture_seeds", "posture_rng_seed", "posture_max_iter"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= (1 if name == "posture_max_iter" else 0)):
                raise ConfigError(f"planner param 'progress.{name}': expected an integer >= "
                                  f"{1 if name == 'posture_max_iter' else 0}, got {v!r}")
        if self.slow_projection_s is not None and not (isinstance(self.slow_projection_s, (int, float))
                                                       and math.isfinite(self.slow_projection_s)
                                                       and self.slow_projection_s > 0):
            raise ConfigError(f"planner param 'progress.slow_projection_s': expected a number > 0 or null, "
                              f"got {self.slow_projection_s!r}")
        if self.recovery not in ("posture", "reseed"):
            raise ConfigError(f"planner param 'progress.recovery': expected 'posture' or 'reseed', got {self.recovery!r}")
        if not (isinstance(self.posture_pose_scale, (int, float)) and math.isfinite(self.posture_pose_scale)
                and self.posture_pose_scale >= 0):
            raise ConfigError(f"planner param 'progress.posture_pose_scale': expected a number >= 0, "
                              f"got {self.posture_pose_scale!r}")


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
    q: np.ndarray | None = None   # (7,) rad, measured (the posture drive's distance to q_ik)


@dataclass(frozen=True)
class ProgressEvent:
    """What happened; ``reseed``: the planner must start the recovery now (``recovery``: the posture
    search, or a cold re-seed); ``posture_off``: the posture drive is over, the OCP's term off."""

    kind: Literal["stuck", "slow", "recovery_posture", "posture_done", "recovered", "recovery_ended", "gave_up"]
    stamp_ns: int
    reason: str                   # one line: why stuck / how it recovered / why it gave up
    position_error_m: float       # now
    orientation_error: float
    closest_position_error_m: float   # the bests reached for this goal
    closest_orientation_error: float
    goal_version: int
    reseed: bool = False
    posture_off: bool = False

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
        self._recovery_kind = "NMPC re-seeded cold"
        self.posture_q: np.ndarray | None = None      # the posture drive's target (phase "posture")
        self._posture_start_ns: int | None = None
        self._posture_ns = round(params.posture_drive_s * NS_PER_S)
        self._stuck_bests = (math.inf, math.inf)
        self._slow_recovery = False
        self.paused = False           # set by the planner while the posture search runs in its thread
        self._slow_ns = round(params.slow_window_s * NS_PER_S)
        self._errors: collections.deque[tuple[int, float]] = collections.deque()   # (stamp, e_p) over slow_window_s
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
        if self.phase == "posture" and self.last is not None:
            out["posture_distance_rad"] = f"{self.posture_distance_rad(self.last.q):.3f}"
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
        self._errors.append((s.stamp_ns, e_p))
        while self._errors and self._errors[0][0] < s.stamp_ns - self._slow_ns:
            self._errors.popleft()
        if self.paused:                   # the posture search runs (realtime): no clock of the recovery counts
            return []
        if self.phase == "posture":
            return self._drive(s)
        if self._window is None:
            self._window = _Window(s.stamp_ns, e_p, e_E)
        w = self._window
        w.solves += 1
        if not s.solve_ok:
            w.failures[s.status_text or "failed"] += 1
        if self._progress(w, e_p, e_E):
            events = []
            if self.phase == "recovering":
                events.append(self._event("recovered", s, f"progress again after the recovery ({self._recovery_kind}; "
                                                          f"{self.since_progress_s():.1f} s into its last part)"))
                self.phase = "progressing"
                self._recovery_start_ns = None
            self._window = _Window(s.stamp_ns, self.best_p_m, self.best_E)
            return events
        if self.phase == "recovering":
            assert self._recovery_start_ns is not None  # set when the recovery began
            if s.stamp_ns - self._recovery_start_ns >= self._recovery_ns:
                if self._slow_recovery:   # it was closing, slowly: back to the pose goal, never given up for that
                    self.phase = "progressing"
                    self._recovery_start_ns = None
                    self._window = _Window(s.stamp_ns, self.best_p_m, self.best_E)
                    self._errors.clear()
                    return [self._event("recovery_ended", s, f"the recovery ({self._recovery_kind}) made no progress "
                                                             f"in {self.params.recovery_s:g} s; back to the pose goal "
                                                             f"(a slow approach is not given up)")]
                return [self._give_up(s, f"{self.reason}; the recovery ({self._recovery_kind}) made no progress "
                                         f"in {self.params.recovery_s:g} s")]
            return []
        reason = self._stuck_reason(w, s)
        slow = False
        if reason is None:
            reason = self._slow_reason(s)
            slow = reason is not None
            if reason is None or self.recoveries >= self.params.max_recoveries:
                return []                 # a slow approach is never given up on: only a recovery is tried
        self.reason = reason
        self._slow_recovery = slow
        if self.recoveries >= self.params.max_recoveries:
            stuck = self._event("stuck", s, reason)
            tried = f"{self.recoveries} recover{'y' if self.recoveries == 1 else 'ies'} already tried"
            return [stuck, self._give_up(s, f"{reason}; no recovery left ({tried})")]
        self.recoveries += 1
        self.phase = "recovering"
        self._recovery_kind = "NMPC re-seeded cold"
        self._recovery_start_ns = s.stamp_ns
        self._stuck_bests = (self.best_p_m, self.best_E)
        self._window = _Window(s.stamp_ns, self.best_p_m, self.best_E)
        return [self._event("slow" if slow else "stuck", s, reason, reseed=True)]

    # ------------------------------------------------------------------ the posture recovery
    def start_posture(self, q_ik: np.ndarray, found: str) -> ProgressEvent:
        """The planner found the posture ``q_ik`` (``found``: how) and drives toward it from now on
        (the last sample's stamp): event ``recovery_posture``."""
        assert self.last is not None and self.phase == "recovering"  # called on the stuck event's recovery
        self.phase = "posture"
        self.posture_q = np.asarray(q_ik, float).copy()
        self._posture_start_ns = self.last.stamp_ns
        self._recovery_kind = "a posture drive to a contact-free IK posture, then the pose goal"
        return self._event("recovery_posture", self.last, f"driving to a contact-free IK posture: {found}; "
                                                          f"after {self.reason}")

    def no_posture(self, why: str) -> ProgressEvent:
        """No posture was found (``why``): the recovery is the NMPC's cold re-seed, from now on."""
        assert self.last is not None
        self._recovery_start_ns = self.last.stamp_ns
        self._window = _Window(self.last.stamp_ns, *self._stuck_bests)
        return self._event("recovery_posture", self.last, f"no contact-free IK posture: {why}; NMPC re-seeded cold "
                                                          f"instead", reseed=True)

    def posture_distance_rad(self, q) -> float:
        """max_i |q_i - q_ik,i| during the drive (inf without a target or a q)."""
        if self.posture_q is None or q is None:
            return math.inf
        return float(np.max(np.abs(np.asarray(q, float) - self.posture_q)))

    def _drive(self, s: ProgressSample) -> list[ProgressEvent]:
        """The posture drive: over when every joint is within posture_near_rad of q_ik or after
        posture_drive_s; then the pose goal alone has recovery_s to make progress."""
        assert self._posture_start_ns is not None
        d = self.posture_distance_rad(s.q)
        waited_ns = s.stamp_ns - self._posture_start_ns
        if d < self.params.posture_near_rad:
            how = f"reached q_ik (every joint within {self.params.posture_near_rad:g} rad) in {waited_ns * 1e-9:.1f} s"
        elif waited_ns >= self._posture_ns:
            how = f"not reached in {self.params.posture_drive_s:g} s (a joint still {d:.3f} rad from q_ik)"
        else:
            return []
        self.phase = "recovering"
        self.posture_q = None
        self._posture_start_ns = None
        self._recovery_start_ns = s.stamp_ns
        self._window = _Window(s.stamp_ns, *self._stuck_bests)
        return [self._event("posture_done", s, f"{how}; the pose goal alone from now on", posture_off=True)]

    # ------------------------------------------------------------------ rules
    def _start_goal(self, s: ProgressSample) -> None:
        self._goal_version = s.goal_version
        self.phase = "progressing"
        self.reason = ""
        self.recoveries = 0
        self.best_p_m = self.best_E = math.inf
        self._window = None
        self._recovery_start_ns = None
        self.posture_q = None
        self._posture_start_ns = None
        self._slow_recovery = False
        self.paused = False
        self._errors.clear()
        self._poses.clear()

    def _progress(self, w: _Window, e_p: float, e_E: float) -> bool:
        """Both errors within their thresholds (or the paper's: module doc), or one not yet within its
        threshold got better by the margin."""
        if e_p < self.position_threshold_m and e_E < self.orientation_threshold:
            return True
        if e_p < POSITION_THRESHOLD_M and e_E < ORIENTATION_THRESHOLD:   # within the paper's: never stuck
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

    def _slow_reason(self, s: ProgressSample) -> str | None:
        """Closing within ``slow_below_m``, but so slowly that at the rate of the last ``slow_window_s``
        the position error would need more than ``slow_projection_s`` to reach its threshold (None:
        off, or not slow)."""
        limit = self.params.slow_projection_s
        if limit is None or self.phase != "progressing" or not self._errors:
            return None
        t0, e0 = self._errors[0]
        span_s = (s.stamp_ns - t0) * 1e-9
        e = float(s.position_error_m)
        thr = max(self.position_threshold_m, 1e-12)
        if span_s < 0.99 * self.params.slow_window_s or e <= thr or e >= self.params.slow_below_m or e0 <= e:
            return None
        rate = math.log(e0 / e) / span_s                     # 1/s, the error's exponential rate
        need_s = math.log(e / thr) / rate
        if need_s <= limit:
            return None
        return (f"closing too slowly: {e * 1e3:.2f} mm from the goal, halving every {math.log(2) / rate:.0f} s over "
                f"the last {span_s:.0f} s: about {need_s:.0f} s more to {thr * 1e3:g} mm")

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
    def _event(self, kind, s: ProgressSample, reason: str, reseed: bool = False,
               posture_off: bool = False) -> ProgressEvent:
        return ProgressEvent(kind, s.stamp_ns, reason, float(s.position_error_m), float(s.orientation_error),
                             self.best_p_m, self.best_E, s.goal_version, reseed, posture_off)

    def _give_up(self, s: ProgressSample, reason: str) -> ProgressEvent:
        self.phase = "gave_up"
        self.reason = reason
        self._recovery_start_ns = None
        self.posture_q = None
        return self._event("gave_up", s, reason)
