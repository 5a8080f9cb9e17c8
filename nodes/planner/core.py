"""The planner's core: the NMPC in the loop, with plain inputs and outputs (no zenoh here).

``PlannerCore`` holds the current goal and, for each state snapshot it is given:

1. decides whether to act on it: its stamp must be at or after the next control instant
   (instants every tau, anchored at the first snapshot acted on; snapshots in between are not
   acted on; a snapshot a little early still counts, see :meth:`PlannerCore.due`) and it must
   be fresh: ``now - stamp <= max_state_age_s`` (default 2 tau), and it still must be when
   the command leaves (:meth:`PlannerCore.release_problem`: a solve frozen by SIGSTOP or
   starved of CPU must not send an answer to a past state);
2. builds the feedback of Section 3 from the measured pose: p = p_world_ee, and the
   orientation as the paper's 9-vector theta = f(R_world_ee), eq. (4), projected onto SO(3)
   (an estimator's R is a rotation up to rounding; one far from it is refused);
   In realtime (``latency_compensation``) the feedback is moved forward by the expected
   latency: the plant applies a command only when it arrives (the solve plus the transport
   after the state's stamp) and runs the previous one until then, so the state the new
   command starts from is the measured one with the last command held for that time
   (exact joint and base integration, the end-effector pose moved by the forward
   kinematics' increment; :meth:`PlannerCore.compensated`). The latency is the median of
   the last few measured state-to-release times plus ``latency_extra_s``;
3. solves the OCP of eq. (15) with the NMPC core (its fallback on failure or overrun is
   used as is: ``shifted`` tail or ``zero``), counts deadline misses (solve time above the
   budget), and checks once more that the command lies in U before it leaves;
4. tracks convergence (:meth:`PlannerCore.assess`, after the command has left: 1-3 are the
   command's path, :meth:`PlannerCore.command`): position error |p - p_r| and
   E^theta = 3 - tr(R R_r^T), eq. (16), both below their thresholds for ``hold_s`` of stamp
   time -> one ``converged`` event, re-armed when the goal changes;
5. supervises progress (:mod:`mmpc.planner.progress`, in :meth:`PlannerCore.assess`): no
   progress for a while, every solve failing or at rest away from the goal -> ``stuck``, a
   cold re-seed of the NMPC (``reset()``) as the recovery, and when that makes no progress
   either, ``gave_up``: from then on every due snapshot is answered with a zero command
   (:meth:`PlannerCore.command`, no solve) until a new goal arrives. The events come back in
   ``PlannerStep.progress_events``.

References are validated before they replace the goal (``set_reference``): finite numbers,
a rotation (||R^T R - I||_F within tolerance, det R > 0) or a unit quaternion (norm within
tolerance), a frame the planner knows, a position inside the NMPC's end-effector box.
A rejected reference leaves the previous goal in place and says why.
"""
from __future__ import annotations

import collections
import dataclasses

import math
import time
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from mmpc.errors import ConfigError
from mmpc.model.pose import (orientation_error_metric, project_so3, rot_from_quat, rot_zyx, vec9,
                             zyx_from_rot)
from mmpc.model.robot import RobotModel, cached_robot
from mmpc.model.scenarios import load_scenarios, parse_number
from mmpc.nmpc.backends import Status
from mmpc.nmpc.closed_loop import integrate_base_pose
from mmpc.nmpc.controller import Fallback, MeasuredState, Nmpc, NmpcResult
from mmpc.planner.params import PlannerParams
from mmpc.planner.progress import HELD_STATUS, HELD_TEXT, ProgressEvent, ProgressSample, ProgressSupervisor
from mmpc.planner.tracking import Tracking

__all__ = ["PlannerCore", "Goal", "StateSnapshot", "ReferenceVerdict", "Skipped", "PlannerStep", "Controller",
           "EARLY_FRACTION_OF_TAU", "HELD_STATUS", "stage_cost"]

NS_PER_S = 1_000_000_000
#: A snapshot at most this fraction of tau before a control instant (and less than half the
#: spacing of the snapshots) counts as at the instant: see :meth:`PlannerCore.due`.
EARLY_FRACTION_OF_TAU = 0.1
#: The latency compensation uses the median of this many last state-to-release times.
LATENCY_WINDOW = 15


# --------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class StateSnapshot:
    """The estimator's snapshot (``robot_state``) in plain numbers."""

    stamp_ns: int                # stamp of the joint state it comes from
    base_pose: np.ndarray        # (x_m, y_m, yaw_rad) of base_link in odom
    q: np.ndarray                # (7,) rad
    p_world_ee: np.ndarray       # (3,) m
    theta_world_ee: np.ndarray   # (9,) f(R_world_ee), the columns of R stacked, eq. (4)

    @classmethod
    def from_pose(cls, stamp_ns: int, base_pose, q, p_world_ee, R_world_ee) -> "StateSnapshot":
        return cls(int(stamp_ns), np.asarray(base_pose, float), np.asarray(q, float),
                   np.asarray(p_world_ee, float), vec9(np.asarray(R_world_ee, float)))


@dataclass(frozen=True)
class Goal:
    """The pose ``ee_link`` is driven to, in odom."""

    p_world_ee: np.ndarray  # (3,) m
    R_world_ee: np.ndarray  # (3, 3), a rotation
    source: str             # where it came from ("scenario 1", "params", "reference topic", ...)
    version: int            # 0 for the first goal, +1 for each accepted change

    def describe(self) -> str:
        p = ", ".join(f"{v:.4g}" for v in self.p_world_ee)
        a = ", ".join(f"{v:.4g}" for v in zyx_from_rot(self.R_world_ee))
        return f"p=[{p}] m, zyx=[{a}] rad ({self.source})"


@dataclass(frozen=True)
class ReferenceVerdict:
    accepted: bool
    reason: str  # why it was rejected, or the new goal described


# --------------------------------------------------------------------------- outputs
@dataclass(frozen=True)
class Skipped:
    """A snapshot the planner did not act on (no command is sent for it)."""

    stamp_ns: int
    kind: Literal["not_due", "stale", "future", "bad_state", "stale_after_solve"]
    reason: str  # one line for diagnostics


@dataclass(frozen=True)
class PlannerStep:
    """One control period's outcome: the command and everything ``solver_stats`` reports."""

    state_stamp_ns: int
    u: np.ndarray                 # (3,) base twist in base_link: forward m/s, left m/s, yaw rad/s, eq. (1)
    qdot: np.ndarray              # (7,) rad/s
    fallback: Fallback            # which command this is: the solve's, the shifted tail, or zero
    backend: str
    status: int                   # 0 = success, else backend-specific
    status_text: str
    iterations: int
    solve_time_s: float
    cost: float                   # J of eq. (13) at the returned solution
    position_error_m: float       # |p - p_r| at the measured state (NaN until assessed)
    orientation_error: float      # E^theta of eq. (16) at the measured state (NaN until assessed)
    deadline_miss: bool           # this solve overran its budget
    deadline_misses: int          # cumulative
    converged: bool               # errors below thresholds for hold_s (this goal)
    newly_converged: bool         # ... and it became true at this step (emit the event once)
    goal_version: int
    R_world_ee_measured: np.ndarray  # (3, 3) the feedback orientation (projected onto SO(3))
    result: NmpcResult            # the NMPC's whole answer (its predicted horizon is computed on demand)
    guard: str = ""               # non-empty when the planner replaced the NMPC's command (why)
    p_world_ee_measured: np.ndarray | None = None  # (3,) the feedback position
    latency_compensation_s: float = 0.0  # the feedback was moved forward by this (the last command held)
    assessed: bool = False        # errors and convergence filled in (PlannerCore.assess)
    held: bool = False            # no solve: the planner gave up on the goal and sends zero (HELD_STATUS)
    progress_events: tuple[ProgressEvent, ...] = ()  # what the progress supervision said at this step

    @property
    def predicted_p_world_ee(self) -> np.ndarray:
        """(N+1, 3) m: the predicted end-effector positions over the horizon, from the measured state."""
        return np.asarray(self.result.predicted_p_world_ee, float).reshape(-1, 3)

    @property
    def predicted_R_world_ee(self) -> np.ndarray:
        """(N+1, 3, 3): the predicted orientations, projected onto SO(3) (not on the command's path)."""
        return np.asarray(self.result.predicted_R_world_ee, float).reshape(-1, 3, 3)


class Controller(Protocol):
    """What the planner needs of the NMPC core: ``mmpc.nmpc.Nmpc.solve`` returning an ``NmpcResult``."""

    def solve(self, measured: MeasuredState, reference: tuple[np.ndarray, np.ndarray]) -> NmpcResult: ...

    # optional: ``reset()`` (``Nmpc.reset``: the next solve starts cold), the progress recovery


# --------------------------------------------------------------------------- helpers
def stage_cost(p_world_ee, R_world_ee, goal: Goal, Q_p: float = 2.0, Q_theta: float = 15.0) -> float:
    """The tracking part of a stage of eq. (13): Q_p |E^p|^2 + Q_theta |E^theta|^2 with the
    9-vector error of eq. (14), E^theta = f(I) - f(R^T R_r) (scalar weights, as Section 4)."""
    e_p = np.asarray(p_world_ee, float) - goal.p_world_ee
    e_th = vec9(np.eye(3)) - vec9(np.asarray(R_world_ee, float).T @ goal.R_world_ee)
    return float(Q_p * e_p @ e_p + Q_theta * e_th @ e_th)


def _finite(*arrays) -> bool:
    return all(bool(np.isfinite(np.asarray(a, float)).all()) for a in arrays)


def _fmt(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in np.asarray(v, float).reshape(-1)) + "]"


# --------------------------------------------------------------------------- the core
class PlannerCore:
    """The NMPC in the loop, without transport. Build once; call ``step`` once a snapshot.

    ``controller``: the NMPC (default: ``mmpc.nmpc.Nmpc(robot, params.nmpc)``, built here,
    before any state arrives: that build is what ``build_time_s`` measures).
    ``wall_clock_budgets``: False (lockstep) builds the default NMPC without its wall-clock
    budgets, so that what it answers does not depend on the machine's load and seeded runs
    repeat exactly; solves longer than the budget are still counted as deadline misses.
    """

    def __init__(self, params: PlannerParams, *, controller: Controller | None = None,
                 first_goal: Goal | None = None, robot: RobotModel | None = None,
                 refuse_future: bool = True, wall_clock_budgets: bool = True,
                 latency_compensation: bool = False) -> None:
        self.params = params
        # realtime only (the node passes params.latency_compensation there): in lockstep the plant
        # waits for the command at the instant, there is no latency to make up for
        self.latency_compensation = latency_compensation
        self._latencies_ns: collections.deque[int] = collections.deque(maxlen=LATENCY_WINDOW)
        self._released: tuple[int, np.ndarray, np.ndarray] | None = None  # (state stamp, u, qdot) last sent
        # a state stamped far ahead of "now" means the clocks disagree (realtime); in lockstep it
        # only means the `clock` sample has not arrived yet (no order across topics): not refused
        self.refuse_future = refuse_future
        self.tau_ns = int(round(params.tau_s * NS_PER_S))
        self.max_age_ns = int(round(params.state_age_limit_s * NS_PER_S))
        self.hold_ns = int(round(params.convergence.hold_s * NS_PER_S))
        self.box_lower_m, self.box_upper_m = _ee_box(params.nmpc)
        self._time_budget_s = _time_budget_s(params)
        if robot is None:
            robot = cached_robot(params.variant)
        self.robot = robot
        self.omega_max_rad_s = float(robot.omega_max_rad_s)
        self.qdot_max_rad_s = np.asarray(robot.qdot_max_rad_s, float)
        self.H = np.asarray(robot.H, float)
        t0 = time.perf_counter()
        if controller is None:
            nmpc_config = params.nmpc if wall_clock_budgets else dataclasses.replace(
                params.nmpc, time_budget_s=None, rti_iteration_budget_s=None)
            controller = Nmpc(robot, nmpc_config)
        self.controller = controller
        self.build_time_s = time.perf_counter() - t0
        self.goal = first_goal if first_goal is not None else goal_from_params(params)
        self._check_goal_in_box(self.goal)
        # trajectory tracking (issue 17, mmpc.planner.tracking): the reference of each period
        self.tracking = Tracking(params.tracking, params.tau_s, params.nmpc.horizon)
        trajectory = params.trajectory_plan
        if trajectory is not None:   # its last pose is the goal once it is over
            self.tracking.follow(trajectory, delay_s=params.tracking.start_s)
            self.goal = Goal(trajectory.p_world_ee[-1].copy(), trajectory.R_world_ee[-1].copy(),
                             f"trajectory, {trajectory.describe()}", self.goal.version)
        # bookkeeping
        self.next_instant_ns: int | None = None
        self.last_acted_ns: int | None = None
        self._last_seen_ns: int | None = None  # stamp of the previous snapshot given to step()
        self._spacing_ns: int | None = None    # between the last two snapshots
        self.deadline_misses = 0
        self.steps = 0
        self.fallbacks: dict[str, int] = {"none": 0, "shifted": 0, "zero": 0}
        self.skipped: dict[str, int] = {"not_due": 0, "stale": 0, "future": 0, "bad_state": 0,
                                        "stale_after_solve": 0}
        self.references_accepted = 0
        self.references_rejected = 0
        self.converged = False
        self._below_since_ns: int | None = None
        c = params.convergence
        self.progress = ProgressSupervisor(params.progress, c.position_threshold_m, c.orientation_threshold)
        self.held_steps = 0
        self.reseeds = 0

    # ------------------------------------------------------------------ goal
    @property
    def time_budget_s(self) -> float:
        return self._time_budget_s

    def set_reference(self, p_world_ee, *, R_world_ee=None, quat_xyzw=None, frame_id: str = "odom",
                      source: str = "reference topic") -> ReferenceVerdict:
        """Validate a new goal; on success it replaces the current one (and re-arms convergence)."""
        checks = self.params.reference_checks
        p = np.asarray(p_world_ee, float).reshape(-1)
        if p.size != 3:
            return self._reject(f"position has {p.size} entries (expected 3)")
        if frame_id not in checks.frames:
            return self._reject(f"frame_id '{frame_id}' (expected one of {', '.join(repr(f) for f in checks.frames)})")
        if (R_world_ee is None) == (quat_xyzw is None):
            return self._reject("give exactly one of a rotation matrix and a quaternion")
        if not _finite(p) or not _finite(R_world_ee if quat_xyzw is None else quat_xyzw):
            return self._reject("NaN or infinite value")
        if quat_xyzw is not None:
            quat = np.asarray(quat_xyzw, float).reshape(-1)
            norm = float(np.linalg.norm(quat)) if quat.size == 4 else math.nan
            if quat.size != 4 or not abs(norm - 1.0) <= checks.quaternion_norm_tolerance:
                return self._reject(f"quaternion norm {norm:.6g} is not 1 (tolerance {checks.quaternion_norm_tolerance:g})")
            R = rot_from_quat(quat)
        else:
            R = np.asarray(R_world_ee, float)
            if R.shape != (3, 3):
                return self._reject(f"rotation has shape {R.shape} (expected 3x3)")
            dev = float(np.linalg.norm(R.T @ R - np.eye(3)))
            if not dev <= checks.rotation_tolerance or np.linalg.det(R) <= 0.0:
                return self._reject(f"not a rotation: ||R^T R - I|| = {dev:.3g} (tolerance {checks.rotation_tolerance:g}), "
                                    f"det R = {np.linalg.det(R):.4g}")
            R = project_so3(R)
        outside = self._box_violation(p)
        if outside:
            return self._reject(outside)
        self.goal = Goal(p.copy(), R, source, self.goal.version + 1)
        self.tracking.stop()
        self.references_accepted += 1
        self.converged = False
        self._below_since_ns = None
        return ReferenceVerdict(True, self.goal.describe())

    def set_trajectory(self, trajectory, t0_ns: int | None = None, source: str = "trajectory topic") -> ReferenceVerdict:
        """Track a checked :class:`~mmpc.model.trajectory.Trajectory` from ``t0_ns`` (None: the next
        instant); its last pose becomes the goal (a new version), reached once it is over."""
        outside = self._box_violation(trajectory.p_world_ee[-1])
        if outside:
            return self._reject(outside)
        self.tracking.follow(trajectory, t0_ns)
        self.goal = Goal(trajectory.p_world_ee[-1].copy(), trajectory.R_world_ee[-1].copy(),
                         f"{source}, {trajectory.describe()}", self.goal.version + 1)
        self.references_accepted += 1
        self.converged = False
        self._below_since_ns = None
        return ReferenceVerdict(True, self.goal.describe())

    def _reject(self, reason: str) -> ReferenceVerdict:
        self.references_rejected += 1
        return ReferenceVerdict(False, f"reference rejected: {reason}; keeping the goal {self.goal.describe()}")

    def _box_violation(self, p: np.ndarray) -> str:
        lo, hi = self.box_lower_m, self.box_upper_m
        bad = [i for i in range(3) if not lo[i] <= p[i] <= hi[i]]
        if not bad:
            return ""
        axes = ", ".join(f"{'xyz'[i]}={p[i]:.4g} m not in [{lo[i]:.4g}, {hi[i]:.4g}]" for i in bad)
        return f"position outside the end-effector box: {axes}"

    def _check_goal_in_box(self, goal: Goal) -> None:
        outside = self._box_violation(goal.p_world_ee)
        if outside:
            raise ConfigError(f"planner: the first goal ({goal.source}): {outside}")

    # ------------------------------------------------------------------ acting
    def due(self, stamp_ns: int) -> bool:
        """Whether a snapshot stamped ``stamp_ns`` is at/after the next control instant.

        "At" allows it to be early by less than ``min(EARLY_FRACTION_OF_TAU tau, spacing / 2)``
        (spacing: between the last two snapshots): a source that samples once a period with some
        jitter is answered every period, while of a faster stream (100 Hz joint-state rate)
        the snapshot nearest the instant, not the one before it, is taken.
        """
        return self.next_instant_ns is None or stamp_ns >= self.next_instant_ns - self.early_tolerance_ns

    @property
    def early_tolerance_ns(self) -> int:
        limit = int(EARLY_FRACTION_OF_TAU * self.tau_ns)
        return limit if self._spacing_ns is None else min(limit, self._spacing_ns // 2)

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

    def step(self, state: StateSnapshot, now_ns: int | None) -> PlannerStep | Skipped:
        """Act on one snapshot if it is due and fresh: solve and return the assessed command
        (``command`` then ``assess``)."""
        out = self.command(state, now_ns)
        return out if isinstance(out, Skipped) else self.assess(out)

    def command(self, state: StateSnapshot, now_ns: int | None) -> PlannerStep | Skipped:
        """The command's path, kept lean (the node puts its result on the wire at once): is the
        snapshot due and fresh, is its orientation a rotation, solve, check U. The step it
        returns is not assessed yet (errors NaN, convergence not updated): call :meth:`assess`
        after the command has left."""
        if self._last_seen_ns is not None and state.stamp_ns > self._last_seen_ns:
            self._spacing_ns = state.stamp_ns - self._last_seen_ns
        self._last_seen_ns = state.stamp_ns
        if not self.due(state.stamp_ns):
            return self._skip(Skipped(state.stamp_ns, "not_due", "between control instants"))
        problem = self.age_problem(state.stamp_ns, now_ns)
        if problem is not None:
            return self._skip(problem)
        R_meas, bad = self._measured_rotation(state)
        if bad:
            return self._skip(Skipped(state.stamp_ns, "bad_state", bad))
        self._advance_instant(state.stamp_ns)
        if self.progress.holds(self.goal.version):  # gave up on this goal: at rest, a zero command each period, no solve
            return self._held_step(state, R_meas)
        measured, ahead_s = self.compensated(self._measured(state, R_meas), state.stamp_ns)
        # a trajectory's stage 0 at the instant the compensated state stands for (realtime: ahead by the latency)
        reference = self.tracking.reference(state.stamp_ns + int(round(ahead_s * NS_PER_S)), self.goal)
        result = self.controller.solve(measured, reference)
        return self._step_from(state, R_meas, result, ahead_s)

    def expected_latency_s(self) -> float:
        """Expected time from a state's stamp to its command taking over at the plant: the median
        of the last measured state-to-release times plus ``latency_extra_s`` (0 before any)."""
        if not self._latencies_ns:
            return 0.0
        return min(float(np.median(self._latencies_ns)) * 1e-9 + self.params.latency_extra_s, self.params.tau_s)

    def compensated(self, measured: MeasuredState, stamp_ns: int) -> tuple[MeasuredState, float]:
        """The state when the command now solved takes over: ``measured`` with the command the
        plant runs now (the last one sent, if it answered the previous instant; else the plant
        is at rest or stopping: none) held for :meth:`expected_latency_s`. (state, seconds ahead)."""
        if not self.latency_compensation or self._released is None:
            return measured, 0.0
        sent_ns, u, qdot = self._released
        dt = self.expected_latency_s()
        if dt <= 0.0 or not 0 < stamp_ns - sent_ns <= self.tau_ns + self.tau_ns // 2:
            return measured, 0.0
        base0 = np.asarray(measured.base_pose, float)
        q0 = np.asarray(measured.q, float)
        base1 = integrate_base_pose(base0, u, dt)
        q1 = q0 + dt * qdot
        p0, R0 = self.robot.fk_world_ee(base0, q0)
        p1, R1 = self.robot.fk_world_ee(base1, q1)
        R = (R1 @ R0.T) @ np.asarray(measured.R_world_ee, float)
        return MeasuredState(base_pose=base1, q=q1, p_world_ee=np.asarray(measured.p_world_ee, float) + (p1 - p0),
                             R_world_ee=R), dt

    def assess(self, step: PlannerStep) -> PlannerStep:
        """The errors of Section 4 at the measured state, |p - p_r| and E^theta of eq. (16), and
        the convergence criterion (below the thresholds for ``hold_s``): off the command's path."""
        if step.assessed:
            return step
        p_meas = np.asarray(step.p_world_ee_measured, float)
        p_ref, R_ref = self.tracking.pose(step.state_stamp_ns, self.goal)   # r(t_k) while a trajectory runs
        e_pos = float(np.linalg.norm(p_meas - p_ref))
        e_rot = orientation_error_metric(step.R_world_ee_measured, R_ref)
        if self.tracking.moving(step.state_stamp_ns):   # convergence and progress wait for its end
            return dataclasses.replace(step, position_error_m=e_pos, orientation_error=e_rot, converged=self.converged,
                                       assessed=True)
        newly = self._update_convergence(step.state_stamp_ns, e_pos, e_rot)
        events = tuple(self.progress.update(ProgressSample(
            stamp_ns=step.state_stamp_ns, position_error_m=e_pos, orientation_error=e_rot,
            solve_ok=step.fallback == "none" and not step.guard, status_text=step.status_text,
            p_world_ee=p_meas, R_world_ee=step.R_world_ee_measured, goal_version=step.goal_version,
            converged=self.converged)))
        if any(e.reseed for e in events):
            self.reseed()
        return dataclasses.replace(step, position_error_m=e_pos, orientation_error=e_rot, converged=self.converged,
                                   newly_converged=newly, assessed=True, progress_events=events)

    def reseed(self) -> None:
        """The progress recovery: the NMPC forgets its warm start, its next solve starts from a new
        (cold) first guess (``Nmpc.reset``; a controller without ``reset`` is left as it is)."""
        reset = getattr(self.controller, "reset", None)
        if callable(reset):
            reset()
            self.reseeds += 1

    def _held_step(self, state: StateSnapshot, R_meas: np.ndarray) -> PlannerStep:
        """The zero command for a snapshot, without a solve (the planner gave up on the goal)."""
        self.held_steps += 1
        p = np.asarray(state.p_world_ee, float)
        n = int(self.params.nmpc.horizon)
        e_p = float(np.linalg.norm(p - self.goal.p_world_ee))
        e_th = orientation_error_metric(R_meas, self.goal.R_world_ee)
        result = NmpcResult(
            u=np.zeros(3), qdot=np.zeros(7), fallback="zero", status=HELD_STATUS, status_text=HELD_TEXT,
            iterations=0, solve_time_s=0.0, solve_cpu_time_s=0.0, cost=math.nan, backend=self.params.nmpc.backend,
            position_error_m=e_p, orientation_error=e_th, predicted_p_world_ee=np.tile(p, (n + 1, 1)),
            predicted_theta=np.tile(vec9(R_meas), (n + 1, 1)), planned_controls=np.zeros((n, 10)))
        return PlannerStep(
            state_stamp_ns=state.stamp_ns, u=np.zeros(3), qdot=np.zeros(7), fallback="zero",
            backend=result.backend, status=HELD_STATUS, status_text=HELD_TEXT, iterations=0, solve_time_s=0.0,
            cost=math.nan, position_error_m=math.nan, orientation_error=math.nan, deadline_miss=False,
            deadline_misses=self.deadline_misses, converged=self.converged, newly_converged=False,
            goal_version=self.goal.version, R_world_ee_measured=R_meas, result=result, p_world_ee_measured=p,
            held=True)

    def release_problem(self, step: PlannerStep, now_ns: int | None) -> Skipped | None:
        """Just before the command leaves: None to send it, or why not (counted as
        ``stale_after_solve``): the state it answers grew older than ``max_state_age_s`` during
        the solve (the process frozen or starved mid-solve), and an answer to a past state
        must not reach the motors stamped as new. ``now_ns`` None (lockstep, no clock yet): sent.
        """
        if now_ns is None or now_ns - step.state_stamp_ns <= self.max_age_ns:
            self._released = (step.state_stamp_ns, np.asarray(step.u, float), np.asarray(step.qdot, float))
            if now_ns is not None:
                self._latencies_ns.append(max(0, now_ns - step.state_stamp_ns))
            return None
        age_ns = now_ns - step.state_stamp_ns
        return self._skip(Skipped(step.state_stamp_ns, "stale_after_solve",
                                  f"state was {age_ns * 1e-9:.3f} s old when its solve ended (> max_state_age_s "
                                  f"{self.max_age_ns * 1e-9:.3f} s): command dropped"))

    def _skip(self, s: Skipped) -> Skipped:
        self.skipped[s.kind] += 1
        return s

    def _advance_instant(self, stamp_ns: int) -> None:
        """Instants k tau from the first snapshot acted on; missed instants are skipped whole."""
        if self.next_instant_ns is None:
            self.next_instant_ns = stamp_ns + self.tau_ns
        else:
            behind = stamp_ns - self.next_instant_ns + self.early_tolerance_ns
            self.next_instant_ns += (behind // self.tau_ns + 1) * self.tau_ns
        self.last_acted_ns = stamp_ns

    def _measured_rotation(self, state: StateSnapshot) -> tuple[np.ndarray, str]:
        """R_world_ee from the snapshot's 9-vector, projected onto SO(3); a reason if it is not a rotation.

        On the command's path, so kept lean: the estimator's R is a rotation up to rounding, and
        then (||M^T M - I||_F below 1e-12, det > 0) M is its own projection to that rounding;
        otherwise one SVD M = U S V^T gives both the check and the projection U V^T."""
        theta = np.asarray(state.theta_world_ee, float).ravel()
        if theta.shape != (9,) or not _finite(theta, state.p_world_ee, state.q, state.base_pose):
            return np.eye(3), "state has a non-finite value or a wrong size"
        M = theta.reshape(3, 3, order="F")  # eq. (4): the columns of R stacked
        D = M.T @ M
        D[0, 0] -= 1.0
        D[1, 1] -= 1.0
        D[2, 2] -= 1.0
        dev = math.sqrt(float((D * D).sum()))  # ||M^T M - I||_F
        (a, b, c), (d, e, f), (g, h, i) = M.tolist()
        det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
        if dev <= 1e-12 and det > 0.0:
            return M.copy(), ""
        U, S, Vt = np.linalg.svd(M)
        dev = float(np.sqrt(np.sum((S * S - 1.0) ** 2)))  # ||M^T M - I||_F = ||S^2 - I||_F
        R = U @ Vt  # = project_so3(M) when det(M) > 0
        if not dev <= self.params.reference_checks.rotation_tolerance or S[2] <= 0.0 or np.linalg.det(R) <= 0.0:
            return np.eye(3), f"state orientation is not a rotation (||R^T R - I|| = {dev:.3g})"
        return R, ""

    @staticmethod
    def _measured(state: StateSnapshot, R_world_ee: np.ndarray) -> MeasuredState:
        return MeasuredState(base_pose=np.asarray(state.base_pose, float), q=np.asarray(state.q, float),
                             p_world_ee=np.asarray(state.p_world_ee, float), R_world_ee=R_world_ee)

    def _step_from(self, state: StateSnapshot, R_meas: np.ndarray, r: NmpcResult, ahead_s: float) -> PlannerStep:
        self.steps += 1
        u = np.asarray(r.u, float).reshape(3)
        qdot = np.asarray(r.qdot, float).reshape(7)
        fallback: Fallback = r.fallback
        solve_time_s = float(r.solve_time_s)
        # a miss: the NMPC gave up on its budget (and used its fallback), or the call as a whole overran
        miss = int(r.status) == Status.TIME_BUDGET or solve_time_s > self._time_budget_s
        self.deadline_misses += int(miss)
        guard = self._outside_U(u, qdot)
        if guard:  # never reached with a correct NMPC core: belt and braces before the wire
            u, qdot, fallback = np.zeros(3), np.zeros(7), "zero"
        self.fallbacks[fallback] = self.fallbacks.get(fallback, 0) + 1
        return PlannerStep(
            state_stamp_ns=state.stamp_ns, u=u, qdot=qdot, fallback=fallback,
            backend=str(r.backend), status=int(r.status), status_text=str(r.status_text),
            iterations=int(r.iterations), solve_time_s=solve_time_s, cost=float(r.cost),
            position_error_m=math.nan, orientation_error=math.nan,
            deadline_miss=miss, deadline_misses=self.deadline_misses, converged=self.converged,
            newly_converged=False, goal_version=self.goal.version,
            R_world_ee_measured=R_meas, result=r, guard=guard, p_world_ee_measured=state.p_world_ee,
            latency_compensation_s=ahead_s)

    def _outside_U(self, u: np.ndarray, qdot: np.ndarray) -> str:
        """Why (u, qdot) is not in U (wheel speeds |H u| <= omega_max, eq. 2; |qdot| <= qdot_max), or ''."""
        if not _finite(u, qdot):
            return "the NMPC returned a non-finite command: sent zero"
        omega = self.H @ u
        rel = 1e-9
        if np.max(np.abs(omega)) > self.omega_max_rad_s * (1 + rel) + 1e-12:
            return f"wheel speeds {_fmt(omega)} rad/s exceed {self.omega_max_rad_s:g}: sent zero"
        if np.any(np.abs(qdot) > self.qdot_max_rad_s * (1 + rel) + 1e-12):
            return f"joint speeds {_fmt(qdot)} rad/s exceed their limits: sent zero"
        return ""

    def _update_convergence(self, stamp_ns: int, e_pos: float, e_rot: float) -> bool:
        c = self.params.convergence
        if e_pos < c.position_threshold_m and e_rot < c.orientation_threshold:
            if self._below_since_ns is None:
                self._below_since_ns = stamp_ns
            if not self.converged and stamp_ns - self._below_since_ns >= self.hold_ns:
                self.converged = True
                return True
        else:
            self._below_since_ns = None  # the hold restarts; once reported, `converged` stays for this goal
        return False

    def counters(self) -> dict[str, int]:
        """Cumulative counts for diagnostics."""
        out = {"steps": self.steps, "deadline_misses": self.deadline_misses,
               "references_accepted": self.references_accepted, "references_rejected": self.references_rejected,
               "held_at_rest": self.held_steps, "reseeds": self.reseeds}
        out.update({f"fallback.{k}": v for k, v in self.fallbacks.items()})
        out.update({f"skipped.{k}": v for k, v in self.skipped.items()})
        return out


# --------------------------------------------------------------------------- params -> goal
def goal_from_params(params: PlannerParams, launch_scenario: dict | None = None) -> Goal:
    """The first goal: ``params.goal``, else the launch file's scenario, else Table 1's ``params.scenario``."""
    if params.goal is not None:
        return Goal(np.asarray(params.goal.p_world_m, float), rot_zyx(*params.goal.zyx_rad), "params goal", 0)
    sc = {k: v for k, v in (launch_scenario or {}).items() if v is not None}
    if "reference_pose_zyx" in sc:
        pose = [parse_number(v, "scenario.reference_pose_zyx") for v in sc["reference_pose_zyx"]]
        if len(pose) != 6:
            raise ConfigError(f"launch scenario: reference_pose_zyx has {len(pose)} numbers (expected 6)")
        return Goal(np.asarray(pose[:3], float), rot_zyx(*pose[3:]), f"launch scenario {sc.get('id', '')}".strip(), 0)
    number = int(sc.get("id", sc.get("scenario", params.scenario)))
    scenarios = load_scenarios(variant=params.variant)
    if number not in scenarios:
        raise ConfigError(f"planner param 'scenario': unknown scenario {number} (expected one of {sorted(scenarios)})")
    s = scenarios[number]
    return Goal(s.p_ref, s.R_ref, f"scenario {number}", 0)


def _ee_box(cfg) -> tuple[np.ndarray, np.ndarray]:
    """The NMPC's end-effector box of X (lower, upper) in odom, m (the real box, not the backed-off one)."""
    return np.asarray(cfg.ee_box_lower_m, float), np.asarray(cfg.ee_box_upper_m, float)


def _time_budget_s(params: PlannerParams) -> float:
    """The NMPC's time budget a solve (inf when it has none)."""
    budget = params.nmpc.time_budget_s
    return math.inf if budget is None else float(budget)
