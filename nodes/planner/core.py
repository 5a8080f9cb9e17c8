"""The planner's core: the NMPC in the loop, with plain inputs and outputs (no zenoh here).

A short orchestrator over three parts, each check and conversion done once, at the boundary:

- :mod:`mmpc.planner.goal`: a reference becomes the :class:`Goal` only if valid
  (``set_reference``); the convergence hold of Section 4;
- :mod:`mmpc.planner.schedule`: whether a snapshot is acted on (due at the next control
  instant, every tau; fresh, also when its command leaves: :meth:`PlannerCore.release_problem`);
- :mod:`mmpc.planner.feedback`: the snapshot checked and its orientation projected onto SO(3)
  once (the measured state), moved forward by the expected latency in realtime.

For each snapshot :meth:`PlannerCore.command` (the command's path) decides, builds the feedback,
solves the OCP of eq. (15) with the NMPC (its fallback on failure or overrun used as is),
counts deadline misses and, for a controller that does not guarantee U itself (``Nmpc`` does:
``commands_in_U``), checks the command against U. :meth:`PlannerCore.assess` (after the put)
computes the errors of Section 4 at the feedback, |p - p_r| and E^theta of eq. (16), the
convergence event and the progress supervision (:mod:`mmpc.planner.progress`: ``stuck``, the
recovery: a contact-free IK posture (:mod:`mmpc.planner.posture`) driven to with the OCP's posture
term, or a cold re-seed; ``gave_up`` -> a zero command every period without a solve until a new
goal). What
happened comes back in the step (``newly_converged``, ``progress_events``, ``guard``, ``held``)
or as :class:`Skipped`; the counters are for diagnostics only.
"""
from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from mmpc.errors import ConfigError
from mmpc.model.metrics import orientation_error, position_error_m, u_violation
from mmpc.model.pose import vec9
from mmpc.model.robot import RobotModel, cached_robot
from mmpc.nmpc.backends import Status
from mmpc.nmpc.controller import Fallback, MeasuredState, Nmpc, NmpcResult, Preview
from mmpc.planner.feedback import LATENCY_WINDOW, LatencyCompensation, StateSnapshot, measured_state
from mmpc.planner.goal import (ConvergenceHold, Goal, ReferenceVerdict, box_violation, check_reference,
                               goal_from_params, stage_cost)
from mmpc.planner.params import PlannerParams
from mmpc.planner.posture import PostureFinder
from mmpc.planner.progress import HELD_STATUS, HELD_TEXT, ProgressEvent, ProgressSample, ProgressSupervisor
from mmpc.planner.schedule import EARLY_FRACTION_OF_TAU, NS_PER_S, Schedule, Skipped
from mmpc.planner.tracking import Tracking

#: ``status_text`` of a period held at rest while the posture recovery's IK runs (realtime)
POSTURE_WAIT_TEXT = "not solved: computing a recovery posture (IK), holding the robot at rest (zero command)"

__all__ = ["PlannerCore", "Goal", "StateSnapshot", "ReferenceVerdict", "Skipped", "PlannerStep", "Controller",
           "EARLY_FRACTION_OF_TAU", "LATENCY_WINDOW", "HELD_STATUS", "NmpcResult", "goal_from_params", "stage_cost"]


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
    q_measured: np.ndarray | None = None          # (7,) rad, the feedback joints
    base_pose_measured: np.ndarray | None = None  # (3,) x_m, y_m, yaw_rad, the feedback base pose

    @property
    def predicted_p_world_ee(self) -> np.ndarray:
        """(N+1, 3) m: the predicted end-effector positions over the horizon, from the measured state."""
        return np.asarray(self.result.predicted_p_world_ee, float).reshape(-1, 3)

    @property
    def predicted_R_world_ee(self) -> np.ndarray:
        """(N+1, 3, 3): the predicted orientations, projected onto SO(3) (not on the command's path)."""
        return np.asarray(self.result.predicted_R_world_ee, float).reshape(-1, 3, 3)


class Controller(Protocol):
    """What the planner needs of the NMPC core: ``mmpc.nmpc.Nmpc.solve`` returning an ``NmpcResult``.

    Optional: ``reset()`` (``Nmpc.reset``: the next solve starts cold), the progress recovery;
    ``commands_in_U = True`` when every command it returns lies in U (then the planner does not
    check it again)."""

    def solve(self, measured: MeasuredState, reference: tuple[np.ndarray, np.ndarray] | Preview) -> NmpcResult:
        """``reference``: the goal (p_world_ee, R_world_ee), or a trajectory's ``Preview`` (a pose a stage)."""


def _fmt(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in np.asarray(v, float).reshape(-1)) + "]"


class PlannerCore:
    """The NMPC in the loop, without transport. Build once; call ``step`` once a snapshot.

    ``controller``: the NMPC (default: ``mmpc.nmpc.Nmpc(robot, params.nmpc)``, built here,
    before any state arrives: that build is what ``build_time_s`` measures).
    ``wall_clock_budgets``: False (lockstep) builds the default NMPC without its wall-clock
    budgets, so that what it answers does not depend on the machine's load and seeded runs
    repeat exactly; solves longer than the budget are still counted as deadline misses.
    ``refuse_future``: refuse snapshots stamped far ahead of now (realtime: the clocks disagree).
    ``latency_compensation``: realtime only (in lockstep the plant waits for the command).
    ``background_recovery``: the posture recovery's IK in a worker thread, the robot held at rest
    meanwhile (realtime); False: at once, in the period of the stuck event (lockstep: the plant
    waits, simulated time stands still, and the same stream gives the same events).
    """

    def __init__(self, params: PlannerParams, *, controller: Controller | None = None,
                 first_goal: Goal | None = None, robot: RobotModel | None = None,
                 refuse_future: bool = True, wall_clock_budgets: bool = True,
                 latency_compensation: bool = False, background_recovery: bool = False) -> None:
        self.params = params
        self.tau_ns = int(round(params.tau_s * NS_PER_S))
        self.max_age_ns = int(round(params.state_age_limit_s * NS_PER_S))
        self.schedule = Schedule(self.tau_ns, self.max_age_ns, refuse_future=refuse_future)
        self.box_lower_m = np.asarray(params.nmpc.ee_box_lower_m, float)  # the real box of X, not the backed-off one
        self.box_upper_m = np.asarray(params.nmpc.ee_box_upper_m, float)
        budget = params.nmpc.time_budget_s
        self.time_budget_s = math.inf if budget is None else float(budget)
        self.robot = robot if robot is not None else cached_robot(params.variant)
        self.feedback = LatencyCompensation(self.robot, params.tau_s, params.latency_extra_s,
                                            enabled=latency_compensation)
        t0 = time.perf_counter()
        if controller is None:
            nmpc_config = params.nmpc if wall_clock_budgets else dataclasses.replace(
                params.nmpc, time_budget_s=None, rti_iteration_budget_s=None)
            controller = Nmpc(self.robot, nmpc_config)
        self.controller = controller
        self.build_time_s = time.perf_counter() - t0
        self._check_U = not getattr(controller, "commands_in_U", False)
        self.goal = first_goal if first_goal is not None else goal_from_params(params)
        outside = box_violation(self.goal.p_world_ee, self.box_lower_m, self.box_upper_m)
        if outside:
            raise ConfigError(f"planner: the first goal ({self.goal.source}): {outside}")
        # trajectory tracking (issue 17, mmpc.planner.tracking): the reference of each period
        self.tracking = Tracking(params.tracking, params.tau_s, params.nmpc.horizon)
        trajectory = params.trajectory_plan
        if trajectory is not None:   # its last pose is the goal once it is over
            self.tracking.follow(trajectory, delay_s=params.tracking.start_s)
            self.goal = Goal(trajectory.p_world_ee[-1].copy(), trajectory.R_world_ee[-1].copy(),
                             f"trajectory, {trajectory.describe()}", self.goal.version)
        c = params.convergence
        self.convergence = ConvergenceHold(c.position_threshold_m, c.orientation_threshold,
                                           int(round(c.hold_s * NS_PER_S)))
        self.progress = ProgressSupervisor(params.progress, c.position_threshold_m, c.orientation_threshold)
        # the posture recovery: only for a controller with the OCP's posture term (Nmpc.set_posture)
        self.posture: PostureFinder | None = None
        if params.progress.recovery == "posture" and callable(getattr(controller, "set_posture", None)) \
                and getattr(getattr(controller, "ocp", None), "posture", False):
            self.posture = PostureFinder(params.variant, params.nmpc, params.progress, params.obstacle_set)
            self.posture.ik        # noqa: B018 - its NLP built now, at start-up, not in the stuck period
        self.background_recovery = bool(background_recovery)
        self._posture_job: tuple[Future, int] | None = None   # (future, goal version) of the IK search under way
        self._posture_on = False          # the controller's posture term is set
        # counts for diagnostics (what happened comes back in the steps themselves)
        self.steps = self.deadline_misses = self.held_steps = self.reseeds = self.posture_recoveries = 0
        self.references_accepted = self.references_rejected = 0
        self.fallbacks: dict[str, int] = {"none": 0, "shifted": 0, "zero": 0}
        self.skipped: dict[str, int] = {"not_due": 0, "stale": 0, "future": 0, "bad_state": 0,
                                        "stale_after_solve": 0}

    @property
    def converged(self) -> bool:
        return self.convergence.converged

    @property
    def next_instant_ns(self) -> int | None:
        return self.schedule.next_instant_ns

    # ------------------------------------------------------------------ goal
    def set_reference(self, p_world_ee, *, R_world_ee=None, quat_xyzw=None, frame_id: str = "odom",
                      source: str = "reference topic") -> ReferenceVerdict:
        """Validate a new goal; on success it replaces the current one (and re-arms convergence)."""
        checked = check_reference(p_world_ee, R_world_ee, quat_xyzw, frame_id, self.params.reference_checks,
                                  self.box_lower_m, self.box_upper_m)
        if isinstance(checked, str):
            self.references_rejected += 1
            return ReferenceVerdict(False, f"reference rejected: {checked}; keeping the goal {self.goal.describe()}")
        self.goal = Goal(checked[0], checked[1], source, self.goal.version + 1)
        self.tracking.stop()
        self.references_accepted += 1
        self.convergence.rearm()
        return ReferenceVerdict(True, self.goal.describe())

    def set_trajectory(self, trajectory, t0_ns: int | None = None, source: str = "trajectory topic") -> ReferenceVerdict:
        """Track a checked :class:`~mmpc.model.trajectory.Trajectory` from ``t0_ns`` (None: the next
        instant); its last pose becomes the goal (a new version), reached once it is over."""
        outside = box_violation(trajectory.p_world_ee[-1], self.box_lower_m, self.box_upper_m)
        if outside:
            self.references_rejected += 1
            return ReferenceVerdict(False, f"reference rejected: {outside}; keeping the goal {self.goal.describe()}")
        self.tracking.follow(trajectory, t0_ns)
        self.goal = Goal(trajectory.p_world_ee[-1].copy(), trajectory.R_world_ee[-1].copy(),
                         f"{source}, {trajectory.describe()}", self.goal.version + 1)
        self.references_accepted += 1
        self.convergence.rearm()
        return ReferenceVerdict(True, self.goal.describe())

    def set_obstacles(self, obstacles) -> None:
        """The obstacle set the controller avoids from its next solve (``Nmpc.set_obstacles``)."""
        set_obstacles = getattr(self.controller, "set_obstacles", None)
        if set_obstacles is None:
            raise ConfigError(f"planner: its controller ({type(self.controller).__name__}) cannot avoid obstacles")
        set_obstacles(obstacles)
        if self.posture is not None:
            self.posture.set_obstacles(obstacles)

    # ------------------------------------------------------------------ the command's path
    def step(self, state: StateSnapshot, now_ns: int | None) -> PlannerStep | Skipped:
        """Act on one snapshot if it is due and fresh: solve and return the assessed command
        (``command`` then ``assess``)."""
        out = self.command(state, now_ns)
        return out if isinstance(out, Skipped) else self.assess(out)

    def command(self, state: StateSnapshot, now_ns: int | None) -> PlannerStep | Skipped:
        """The command's path, kept lean (the node puts its result on the wire at once): is the
        snapshot due and fresh, the feedback, solve, (U). The step it returns is not assessed yet
        (errors NaN, convergence not updated): call :meth:`assess` after the command has left."""
        sched = self.schedule
        sched.seen(state.stamp_ns)
        if not sched.due(state.stamp_ns):
            return self._skip(Skipped(state.stamp_ns, "not_due", "between control instants"))
        problem = sched.age_problem(state.stamp_ns, now_ns)
        if problem is not None:
            return self._skip(problem)
        measured = measured_state(state, self.params.reference_checks.rotation_tolerance)
        if isinstance(measured, str):
            return self._skip(Skipped(state.stamp_ns, "bad_state", measured))
        sched.advance(state.stamp_ns)
        if self.progress.holds(self.goal.version):  # gave up on this goal: at rest, a zero command each period, no solve
            return self._held_step(state.stamp_ns, measured)
        if self._posture_job is not None and not self._posture_job[0].done():   # realtime: the IK runs, at rest
            return self._held_step(state.stamp_ns, measured, POSTURE_WAIT_TEXT)
        start, ahead_s = self.feedback.compensated(measured, state.stamp_ns)
        # a trajectory's stage 0 at the instant the compensated state stands for (realtime: ahead by the latency)
        reference = self.tracking.reference(state.stamp_ns + int(round(ahead_s * NS_PER_S)), self.goal)
        result = self.controller.solve(start, reference)
        return self._step_from(state.stamp_ns, measured, result, ahead_s)

    def release_problem(self, step: PlannerStep, now_ns: int | None) -> Skipped | None:
        """Just before the command leaves: None to send it, or why not (``stale_after_solve``): the
        state it answers grew older than ``max_state_age_s`` during the solve."""
        late = self.schedule.stale_at_release(step.state_stamp_ns, now_ns)
        if late is not None:
            return self._skip(late)
        self.feedback.released(step.state_stamp_ns, step.u, step.qdot, now_ns)
        return None

    # ------------------------------------------------------------------ off the command's path
    def assess(self, step: PlannerStep) -> PlannerStep:
        """The errors of Section 4 at the measured state, |p - p_r| and E^theta of eq. (16), and
        the convergence criterion (below the thresholds for ``hold_s``): off the command's path."""
        if step.assessed:
            return step
        p_meas = np.asarray(step.p_world_ee_measured, float)
        p_ref, R_ref = self.tracking.pose(step.state_stamp_ns, self.goal)   # r(t_k) while a trajectory runs
        e_pos = position_error_m(p_meas, p_ref)
        e_rot = orientation_error(step.R_world_ee_measured, R_ref)
        if self.tracking.moving(step.state_stamp_ns):   # convergence and progress wait for its end
            return dataclasses.replace(step, position_error_m=e_pos, orientation_error=e_rot, converged=self.converged,
                                       assessed=True)
        newly = self.convergence.update(step.state_stamp_ns, e_pos, e_rot)
        waiting = step.held and step.status_text == POSTURE_WAIT_TEXT   # at rest on purpose: not a failed solve
        events = self.progress.update(ProgressSample(
            stamp_ns=step.state_stamp_ns, position_error_m=e_pos, orientation_error=e_rot,
            solve_ok=(step.fallback == "none" and not step.guard) or waiting, status_text=step.status_text,
            p_world_ee=p_meas, R_world_ee=step.R_world_ee_measured, goal_version=step.goal_version,
            converged=self.converged, q=step.q_measured))
        if any(e.reseed for e in events):
            self._start_recovery(step)
        events += self._poll_posture()
        if self._posture_on and self.progress.phase != "posture":   # drive over, converged, gave up or a new goal
            getattr(self.controller, "set_posture")(None)   # self.posture is built only for a controller with it
            self._posture_on = False
        return dataclasses.replace(step, position_error_m=e_pos, orientation_error=e_rot, converged=self.converged,
                                   newly_converged=newly, assessed=True, progress_events=tuple(events))

    def _start_recovery(self, step: PlannerStep) -> None:
        """The stuck event's recovery: the posture search (at once or in the worker thread), else a cold re-seed."""
        if self.posture is None or step.q_measured is None or step.base_pose_measured is None:
            self.reseed()
            return
        job = self.posture.start(self.goal.p_world_ee, self.goal.R_world_ee, step.base_pose_measured, step.q_measured,
                                 self.background_recovery)
        self._posture_job = (job, self.goal.version)
        self.progress.paused = not job.done()     # the recovery's clocks wait for the search (realtime)

    def _poll_posture(self) -> list[ProgressEvent]:
        """The posture search's result, once it is there: the drive starts (``recovery_posture``), or,
        with no posture found, the cold re-seed."""
        if self._posture_job is None or not self._posture_job[0].done():
            return []
        job, version = self._posture_job
        self._posture_job = None
        self.progress.paused = False
        if version != self.goal.version or self.progress.phase != "recovering":
            return []                      # a new goal (or convergence) came meanwhile
        try:
            choice = job.result()
        except Exception as exc:  # noqa: BLE001 - said in the event; the recovery falls back to the re-seed
            self.reseed()
            return [self.progress.no_posture(f"the IK failed: {type(exc).__name__}: {exc}")]
        if choice.q_rad is None:
            self.reseed()
            return [self.progress.no_posture(choice.describe())]
        p = self.params.progress
        getattr(self.controller, "set_posture")(choice.q_rad, p.posture_weight, p.posture_pose_scale)
        self._posture_on = True
        self.posture_recoveries += 1
        return [self.progress.start_posture(choice.q_rad, f"{choice.describe()}; w_q={p.posture_weight:g}, "
                                                          f"pose terms x{p.posture_pose_scale:g}")]

    def close(self) -> None:
        """Ends the posture search's worker thread, if any."""
        if self.posture is not None:
            self.posture.close()

    def reseed(self) -> None:
        """The progress recovery: the NMPC forgets its warm start, its next solve starts from a new
        (cold) first guess (``Nmpc.reset``; a controller without ``reset`` is left as it is)."""
        reset = getattr(self.controller, "reset", None)
        if callable(reset):
            reset()
            self.reseeds += 1

    def counters(self) -> dict[str, int]:
        """Cumulative counts for diagnostics."""
        out = {"steps": self.steps, "deadline_misses": self.deadline_misses,
               "references_accepted": self.references_accepted, "references_rejected": self.references_rejected,
               "held_at_rest": self.held_steps, "reseeds": self.reseeds, "posture_recoveries": self.posture_recoveries}
        out.update({f"fallback.{k}": v for k, v in self.fallbacks.items()})
        out.update({f"skipped.{k}": v for k, v in self.skipped.items()})
        return out

    # ------------------------------------------------------------------ helpers
    def _skip(self, s: Skipped) -> Skipped:
        self.skipped[s.kind] += 1
        return s

    def _held_step(self, stamp_ns: int, m: MeasuredState, text: str = HELD_TEXT) -> PlannerStep:
        """The zero command for a snapshot, without a solve (the planner gave up on the goal, or
        waits for the posture search)."""
        self.held_steps += 1
        n = int(self.params.nmpc.horizon)
        result = NmpcResult(  # the errors are the step's, computed once, by assess
            u=np.zeros(3), qdot=np.zeros(7), fallback="zero", status=HELD_STATUS, status_text=text,
            iterations=0, solve_time_s=0.0, solve_cpu_time_s=0.0, cost=math.nan, backend=self.params.nmpc.backend,
            predicted_p_world_ee=np.tile(m.p_world_ee, (n + 1, 1)),
            predicted_theta=np.tile(vec9(m.R_world_ee), (n + 1, 1)), planned_controls=np.zeros((n, 10)))
        return PlannerStep(
            state_stamp_ns=stamp_ns, u=np.zeros(3), qdot=np.zeros(7), fallback="zero",
            backend=result.backend, status=HELD_STATUS, status_text=text, iterations=0, solve_time_s=0.0,
            cost=math.nan, position_error_m=math.nan, orientation_error=math.nan, deadline_miss=False,
            deadline_misses=self.deadline_misses, converged=self.converged, newly_converged=False,
            goal_version=self.goal.version, R_world_ee_measured=m.R_world_ee, result=result,
            p_world_ee_measured=m.p_world_ee, held=True, q_measured=np.asarray(m.q, float),
            base_pose_measured=np.asarray(m.base_pose, float))

    def _step_from(self, stamp_ns: int, m: MeasuredState, r: NmpcResult, ahead_s: float) -> PlannerStep:
        self.steps += 1
        u = np.asarray(r.u, float).reshape(3)
        qdot = np.asarray(r.qdot, float).reshape(7)
        fallback: Fallback = r.fallback
        solve_time_s = float(r.solve_time_s)
        # a miss: the NMPC gave up on its budget (and used its fallback), or the call as a whole overran
        miss = int(r.status) == Status.TIME_BUDGET or solve_time_s > self.time_budget_s
        self.deadline_misses += int(miss)
        guard = self._outside_U(u, qdot) if self._check_U else ""
        if guard:  # a controller that does not guarantee U: zero before the wire
            u, qdot, fallback = np.zeros(3), np.zeros(7), "zero"
        self.fallbacks[fallback] = self.fallbacks.get(fallback, 0) + 1
        return PlannerStep(
            state_stamp_ns=stamp_ns, u=u, qdot=qdot, fallback=fallback,
            backend=str(r.backend), status=int(r.status), status_text=str(r.status_text),
            iterations=int(r.iterations), solve_time_s=solve_time_s, cost=float(r.cost),
            position_error_m=math.nan, orientation_error=math.nan,
            deadline_miss=miss, deadline_misses=self.deadline_misses, converged=self.converged,
            newly_converged=False, goal_version=self.goal.version,
            R_world_ee_measured=m.R_world_ee, result=r, guard=guard, p_world_ee_measured=m.p_world_ee,
            latency_compensation_s=ahead_s, q_measured=np.asarray(m.q, float), base_pose_measured=np.asarray(m.base_pose, float))

    def _outside_U(self, u: np.ndarray, qdot: np.ndarray) -> str:
        """Why (u, qdot) is not in U (:func:`mmpc.model.metrics.u_violation` above 1e-9, relative), or ''."""
        robot = self.robot
        excess = u_violation(robot.H, robot.omega_max_rad_s, robot.qdot_max_rad_s, u, qdot)
        if excess <= 1e-9:
            return ""
        if not math.isfinite(excess):
            return "the NMPC returned a non-finite command: sent zero"
        omega = np.asarray(robot.H, float) @ u
        if np.max(np.abs(omega)) > robot.omega_max_rad_s * (1 + 1e-9):
            return f"wheel speeds {_fmt(omega)} rad/s exceed {robot.omega_max_rad_s:g}: sent zero"
        return f"joint speeds {_fmt(qdot)} rad/s exceed their limits: sent zero"
