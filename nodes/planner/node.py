"""The planner node: the thin shell around :class:`mmpc.planner.core.PlannerCore` (the NMPC in the loop).

    mmpc node planner [--timing lockstep] [--set scenario=3] [--set nmpc.backend=ipopt]

Declared in one place (``setup``):

- subscribes ``robot_state`` (the estimator's snapshots; the newest waiting one is handled)
  and ``reference`` (latched: a goal published before the planner started still arrives);
- publishes, for each control period acted on: ``cmd`` (first: it is on the control path),
  ``solver_stats`` (same header stamp and state stamp), ``predicted_path`` (odom);
  ``events``: ``converged <detail>`` once per goal (the launcher's stop condition),
  ``goal <pose> goal=<version>`` at start (version 0, the launch file's goal) and when a
  reference is accepted, ``goal_rejected <reason>`` when one is refused; ``stuck``,
  ``recovery_posture``, ``posture_done``, ``recovered``, ``gave_up`` from the progress
  supervision (:mod:`mmpc.planner.progress`; ``gave_up`` once a goal, then a zero command every
  period); ``diagnostics`` statuses
  ``<instance>: goal``, ``: state``, ``: solver``, ``: progress`` (WARN while stuck and
  recovering, ERROR once it gave up);
- a timer every tau on the node's clock that reports when no command went out for longer than
  ``max_state_age_s`` and why (no state, a stale state);
- a command whose state has grown older than ``max_state_age_s`` by the end of its solve (the
  process frozen or starved mid-solve) is dropped, counted (``skipped.stale_after_solve``)
  and reported on the ``state`` status;
- ``goal/active`` (PoseStamped in odom, latched): the goal being pursued, at start and on
  each accepted change (a ``get`` on it returns the goal in force);
- trajectories (issue 17, :mod:`mmpc.planner.tracking`): the params' ``trajectory`` from the first
  instant (+ ``tracking.start_s``); ``trajectory`` (latched nav_msgs/Path, :mod:`mmpc.msgs.trajectory`)
  replaces the goal with a new one when well formed and within the box and U (event
  ``trajectory <goal> goal=<version>``), else ``trajectory_rejected <reason>``; the trajectory in
  force is published, latched, on ``trajectory/active`` (sampled, absolute stamps) once it starts
  (an empty Path at start and when a goal replaces it: none in force);
- parameters: :class:`mmpc.planner.params.PlannerParams`.
- obstacles: the NMPC avoids the params' set (the launch file's ``obstacles:``) from the start;
  ``obstacles`` (latched MarkerArray, :mod:`mmpc.msgs.obstacles`) replaces it from the next
  solve when well formed and clear of the robot's latest state, else it is refused (event
  ``obstacles_rejected``, WARN on the ``: obstacles`` status) and the set in use kept; the set in
  use is published, latched, on ``obstacles/active`` (at start and on each change; event ``obstacles``).

When it acts (the same rule in both timings, on the stamps of the snapshots): on the first
snapshot whose stamp is at or after the next control instant (instants every tau from the
first snapshot acted on), at once when it arrives, if it is fresh (``now - stamp <=
max_state_age_s``; ``now`` = the wall clock in realtime, the latest ``clock`` sample in
lockstep). In lockstep the plant publishes a joint state at each instant k tau and waits for
the command answering it; in realtime the snapshots come at the joint-state rate and the
planner answers one per period, as soon as it arrives (so the state-to-command latency is
the solve plus transport, not a timer's phase).

The solver is built in ``setup``, before the node's liveliness token appears and before any
state is received (the time is logged).
"""
from __future__ import annotations

import collections
import gc
import time

import numpy as np

from mmpc.errors import ConfigError, MessageError
from mmpc.msgs import obstacles as obstacle_msgs
from mmpc.msgs import trajectory as trajectory_msgs
from mmpc.planner import messages
from mmpc.planner.core import PlannerCore, PlannerStep, Skipped
from mmpc.planner.feedback import StateSnapshot
from mmpc.planner.goal import goal_from_params
from mmpc.planner.params import PlannerParams
from mmpc.runtime import diagnostics as diag
from mmpc.runtime.inputs import Received
from mmpc.runtime.node import Node

__all__ = ["PlannerNode"]

_LATENCY_WINDOW = 2000  # periods kept for the latency figures in diagnostics


class PlannerNode(Node):
    """The NMPC on the wire."""

    kind = "planner"
    Params = PlannerParams
    _snapshot: StateSnapshot | None  # the newest state received (on_state), for the obstacles' clearance check

    # ------------------------------------------------------------------ declarations
    def on_stop(self) -> None:
        self.core.close()          # the posture search's worker thread (realtime), if it ran

    def setup(self) -> None:
        p: PlannerParams = self.params
        self._shown: dict[str, tuple[int, str]] = {}  # status -> (level, message) last reported
        t0 = time.perf_counter()
        self.core = PlannerCore(p, first_goal=goal_from_params(p, self.ctx.scenario),
                                refuse_future=self.ctx.timing == "realtime",
                                wall_clock_budgets=self.ctx.timing == "realtime",
                                latency_compensation=p.latency_compensation and self.ctx.timing == "realtime",
                                background_recovery=self.ctx.timing == "realtime")
        self.log(f"{self.name}: solver ({p.nmpc.backend}, N={p.nmpc.horizon}, tau={p.tau_s} s) built in "
                 f"{self.core.build_time_s:.2f} s (setup {time.perf_counter() - t0:.2f} s); {self.ctx.timing}; "
                 f"goal {self.core.goal.describe()}")
        self.tau_ns = self.core.tau_ns
        self.out_cmd = self.publish("cmd")
        self.out_stats = self.publish("solver_stats")
        self.out_path = self.publish("predicted_path")
        self.out_goal = self.publish("goal/active")
        self.reference_in = self.subscribe("reference", depth=16, on_message=self.on_reference)
        self.out_trajectory = self.publish("trajectory/active")
        self.trajectory_in = self.subscribe("trajectory", depth=4, on_message=self.on_trajectory)
        self.state_in = self.subscribe("robot_state", depth=64, on_message=self.on_state)
        self.every(p.tau_s, self.on_tick)
        self._setup_obstacles(p)
        self._last_state_stamp_ns: int | None = None   # newest snapshot received
        self._first_state_stamp_ns: int | None = None  # the first one (the origin of `converged t=`)
        self._last_command_state_ns: int | None = None  # state stamp of the last command sent
        self._solve_times_s: collections.deque[float] = collections.deque(maxlen=_LATENCY_WINDOW)
        # per period, us: state publication -> taken by this loop (wire + wait); taken -> cmd put, minus the solve
        self._wire_in_us: collections.deque[float] = collections.deque(maxlen=_LATENCY_WINDOW)
        self._handling_us: collections.deque[float] = collections.deque(maxlen=_LATENCY_WINDOW)
        self._last_step: PlannerStep | None = None
        self._state_figures: dict = {}   # refreshed by on_figures (the statuses hold these dicts)
        self._solver_figures: dict = {"build_time_s": f"{self.core.build_time_s:.3f}", "backend": p.nmpc.backend}
        self.every(self.ctx.diagnostics_period_s, self.on_figures, wall=True)
        self.report("goal", diag.OK, f"goal {self.core.goal.describe()}")
        self.report("state", diag.OK, "waiting for the first robot_state", self._state_figures)
        self.report("solver", diag.OK, f"built in {self.core.build_time_s:.2f} s, no solve yet", self._solver_figures)
        self._progress_figures: dict = {}
        self.report("progress", diag.OK, "no goal pursued yet" if p.progress.enabled else "supervision off",
                    self._progress_figures)
        # issue 14: the solver's objects (CasADi, pinocchio, numpy) never die; frozen, the collector
        # no longer walks them, and on_state runs with it off (a collection waits for the idle loop)
        gc.collect()
        gc.freeze()

    # ------------------------------------------------------------------ inputs
    def on_reference(self, rx: Received) -> None:
        tracking = self.core.tracking.trajectory is not None
        verdict = self.core.set_reference(**messages.reference_fields(rx.msg))
        if verdict.accepted:
            if tracking:   # the goal replaced the trajectory: none in force
                self.out_trajectory.put(trajectory_msgs.path_msg([], [], [], self.now_ns() or 0))
            self.log(f"{self.name}: new goal {verdict.reason}")
            self._announce_goal()
            self._report_now("goal", diag.OK, f"goal {verdict.reason}")
        else:
            self.log(f"{self.name}: {verdict.reason}")
            self.emit_event("goal_rejected", verdict.reason)
            self._report_now("goal", diag.WARN, verdict.reason)

    def on_trajectory(self, rx: Received) -> None:
        """A trajectory to track (checked like the params' one: the box, the speeds within U)."""
        p = self.params
        try:
            traj, t0_ns = trajectory_msgs.trajectory_from_path(rx.msg)
            box_lower_m, box_upper_m = p.nmpc.ee_box_backed_off_m
            traj.check(box_lower_m, box_upper_m, self._trajectory_limits(),
                       box_name="the OCP's end-effector box (backed off)")
        except (MessageError, ConfigError) as exc:
            verdict_text = f"trajectory rejected: {exc}; keeping the goal {self.core.goal.describe()}"
            self.core.references_rejected += 1
        else:
            verdict = self.core.set_trajectory(traj, t0_ns)
            if verdict.accepted:
                self.log(f"{self.name}: new trajectory, goal {verdict.reason}")
                self.emit_event("trajectory", f"{traj.describe()} goal={self.core.goal.version}")
                self._announce_goal()
                self._report_now("goal", diag.OK, f"tracking a trajectory, then goal {verdict.reason}")
                return
            verdict_text = verdict.reason
        self.log(f"{self.name}: {verdict_text}")
        self.emit_event("trajectory_rejected", verdict_text)
        self._report_now("goal", diag.WARN, verdict_text)

    def _trajectory_limits(self):
        from mmpc.model.trajectory import TrajectoryLimits

        return TrajectoryLimits.from_robot(self.core.robot)

    def on_state(self, rx: Received) -> None:
        gc.disable()  # no collection pause between a state and its command (setup's comment)
        try:
            self._on_state(rx)
        finally:
            gc.enable()

    def _on_state(self, rx: Received) -> None:
        rx = self.state_in.latest() or rx  # act on the newest snapshot waiting
        snapshot = messages.snapshot_from_msg(rx.msg)
        self._last_state_stamp_ns = snapshot.stamp_ns
        self._snapshot = snapshot
        if self._first_state_stamp_ns is None:
            self._first_state_stamp_ns = snapshot.stamp_ns
        out = self.core.command(snapshot, self.now_ns())  # assessed after the put
        if isinstance(out, Skipped):
            if out.kind != "not_due":
                self._report_now("state", diag.WARN, out.reason, self._state_values(snapshot.stamp_ns))
            return
        self._publish_step(out, rx)

    # ------------------------------------------------------------------ outputs
    def _publish_step(self, step: PlannerStep, rx: Received) -> None:
        now = self.now_ns()
        late = self.core.release_problem(step, now)  # the last check before the wire
        if late is not None:
            self._report_now("state", diag.WARN, late.reason, self._state_values(step.state_stamp_ns))
            self._emit_events(self.core.assess(step))  # e.g. it did converge: the launcher must hear it
            return
        stamp_ns = max(step.state_stamp_ns, now if now is not None else step.state_stamp_ns)
        sent = self.out_cmd.put(messages.command_msg(step, stamp_ns), hand_off=True)  # out before the stats and the path
        t_put_ns = sent.source_timestamp_ns
        # what follows is off the command's path
        self._wire_in_us.append((rx.receive_ns - rx.source_timestamp_ns) * 1e-3)
        self._handling_us.append((t_put_ns - rx.receive_ns) * 1e-3 - step.solve_time_s * 1e6)
        step = self.core.assess(step)
        self._last_command_state_ns = step.state_stamp_ns
        if not step.held:
            self._solve_times_s.append(step.solve_time_s)
        self.out_stats.put(messages.solver_stats_msg(step, stamp_ns))
        self.out_path.put(messages.path_msg(step, stamp_ns, self.tau_ns))
        self._emit_events(step)
        self._report_step(step)
        announced = self.core.tracking.take_announcement()   # a trajectory just started: trajectory/active
        if announced is not None:
            self.out_trajectory.put(trajectory_msgs.path_msg(*announced))
            tr = self.core.tracking
            traj = tr.trajectory
            assert traj is not None  # announced: a trajectory is in force
            self.emit_event("trajectory_started", f"t0_ns={tr.t0_ns} period_s={traj.period_s:g} "
                                                  f"passes={traj.repeat} preview={str(tr.params.preview).lower()} "
                                                  f"goal={self.core.goal.version}")

    def _emit_events(self, step: PlannerStep) -> None:
        """``converged`` and the progress supervision's events of this step, and the ``progress`` status."""
        # t: since the first state received (lockstep: simulated time; realtime: not the epoch)
        t0_ns = self._first_state_stamp_ns or 0
        if step.newly_converged:
            t_s = (step.state_stamp_ns - t0_ns) * 1e-9
            detail = (f"t={t_s:.3f}s position_error_m={step.position_error_m:.3g} "
                      f"orientation_error={step.orientation_error:.3g} goal={step.goal_version}")
            self.emit_event("converged", detail)
            self.log(f"{self.name}: converged ({detail})")
        for event in step.progress_events:
            detail = event.detail(t0_ns)
            self.emit_event(event.kind, detail)
            self.log(f"{self.name}: {event.kind} ({detail})")
        self._report_progress(step.progress_events[-1] if step.progress_events else None)

    def _report_progress(self, event) -> None:
        """The ``progress`` status: its level follows the supervisor's phase; each event is published at once."""
        sup = self.core.progress
        self._progress_figures.clear()
        self._progress_figures.update(sup.summary())
        if sup.phase == "gave_up":
            level, msg = diag.ERROR, f"gave up on goal {self.core.goal.version}: {sup.reason}; holding the robot at rest"
        elif sup.phase == "posture":
            level, msg = diag.WARN, (f"stuck: {sup.reason}; recovering: driving to a contact-free IK posture, "
                                     f"{sup.posture_distance_rad(sup.last.q if sup.last else None):.2f} rad to go")
        elif sup.phase == "recovering":
            level, msg = diag.WARN, f"stuck: {sup.reason}; recovering, {sup.recovery_left_s():.1f} s left"
        elif sup.phase == "converged":
            level, msg = diag.OK, f"converged on goal {self.core.goal.version}"
        elif sup.phase == "off":
            level, msg = diag.OK, "supervision off"
        else:
            level, msg = diag.OK, f"progressing (last progress {sup.since_progress_s():.1f} s ago)"
        (self._report_now if event is not None else self.report)("progress", level, msg, self._progress_figures)

    def _report_step(self, step: PlannerStep) -> None:
        """The statuses after a step: only the level and message here; the figures at the diagnostics period."""
        self._last_step = step
        self.report("state", diag.OK, "acting on robot_state every period", self._state_figures)
        if step.held:
            self.report("solver", diag.WARN, "not solving: gave up on the goal, holding the robot at rest",
                        self._solver_figures)
        elif step.guard:
            self._report_now("solver", diag.ERROR, step.guard, self._solver_figures)
        elif step.fallback != "none" or step.deadline_miss:
            why = (f"overran its budget ({step.solve_time_s * 1e3:.1f} ms > {self.core.time_budget_s * 1e3:.1f} ms)"
                   if step.deadline_miss else f"failed ({step.status_text or step.status})")
            self.report("solver", diag.WARN, f"solve at t={step.state_stamp_ns * 1e-9:.3f} s {why}: "
                                             f"sent the {step.fallback} fallback", self._solver_figures)
        else:
            self.report("solver", diag.OK, f"solving ({step.backend})", self._solver_figures)

    def on_figures(self, _now_ns: int) -> None:
        """Refresh the figures the statuses carry (wall timer, at the diagnostics period)."""
        self._state_figures.clear()
        self._state_figures.update(self._state_values(self._last_state_stamp_ns))
        step = self._last_step
        if step is not None:
            self._solver_figures.update(self._step_figures(step))
        for what, figures in (("state", self._state_figures), ("solver", self._solver_figures)):
            level, message = self._shown[what]
            self.report(what, level, message, figures)

    def _step_figures(self, step: PlannerStep) -> dict[str, str]:
        return {
            "backend": step.backend, "last_status": f"{step.status} {step.status_text}".strip(),
            "last_solve_time_ms": f"{step.solve_time_s * 1e3:.2f}",
            "max_solve_time_ms": f"{max(self._solve_times_s, default=0.0) * 1e3:.2f}",
            "time_budget_ms": f"{self.core.time_budget_s * 1e3:.1f}",
            "position_error_m": f"{step.position_error_m:.4g}", "orientation_error": f"{step.orientation_error:.4g}",
            "converged": str(step.converged), "latency_compensation_ms": f"{step.latency_compensation_s * 1e3:.1f}",
            **{k: str(v) for k, v in self.core.counters().items()},
            **_percentiles("solve_time_us", (t * 1e6 for t in self._solve_times_s)),
            **_percentiles("state_wire_in_us", self._wire_in_us),
            **_percentiles("state_to_command_minus_solve_us", self._handling_us)}

    # ------------------------------------------------------------------ liveness
    def on_tick(self, now_ns: int) -> None:
        """Say why no command went out when none did for longer than the state age limit."""
        limit = self.core.max_age_ns
        last = self._last_command_state_ns
        if last is not None and now_ns - last <= limit:
            return
        if self._last_state_stamp_ns is None:
            reason = "no robot_state received yet: no command sent"
        elif now_ns - self._last_state_stamp_ns > limit:
            reason = (f"latest robot_state is {(now_ns - self._last_state_stamp_ns) * 1e-9:.3f} s old "
                      f"(> max_state_age_s {limit * 1e-9:.3f} s): no command sent")
        else:
            return  # fresh states arrive and are being acted on (or skipped for a reason already reported)
        level = diag.OK if self._last_state_stamp_ns is None and last is None else diag.WARN
        self.report("state", level, reason, self._state_values(self._last_state_stamp_ns))

    def _state_values(self, stamp_ns: int | None) -> dict:
        now = self.now_ns()
        values = {k: str(v) for k, v in self.core.counters().items() if k.startswith("skipped.")}
        if stamp_ns is not None and now is not None:
            values["state_age_s"] = f"{(now - stamp_ns) * 1e-9:.4f}"
        values["max_state_age_s"] = f"{self.core.max_age_ns * 1e-9:.3f}"
        return values

    def report(self, what: str, level: int, message: str, values: dict | None = None) -> None:
        self._shown[what] = (level, message)
        super().report(what, level, message, values)

    def _report_now(self, what: str, level: int, message: str, values: dict | None = None) -> None:
        """``report`` and publish at once even when the level did not change (each rejection is news)."""
        self.report(what, level, message, values)
        self._status_changed = True

    # ------------------------------------------------------------------ obstacles
    def _setup_obstacles(self, p: PlannerParams) -> None:
        self.obstacles = p.obstacle_set
        if self.obstacles:  # an Nmpc starts with none
            self.core.set_obstacles(self.obstacles)
        self._snapshot = None  # the newest state: a new set must leave the robot room
        self.out_obstacles = self.publish("obstacles/active")
        self.obstacles_in = self.subscribe("obstacles", depth=4, on_message=self.on_obstacles)
        self.report("obstacles", diag.OK, f"avoiding {obstacle_msgs.describe(self.obstacles)} (launch file)")

    def on_start(self) -> None:
        self.out_obstacles.put(obstacle_msgs.markers_msg(self.obstacles, self.now_ns() or 0))
        self.out_trajectory.put(trajectory_msgs.path_msg([], [], [], self.now_ns() or 0))   # none in force yet
        self._announce_goal()

    def _announce_goal(self) -> None:
        """The goal in force on ``goal/active`` (latched) and as a ``goal ... goal=<version>`` event."""
        g = self.core.goal
        self.out_goal.put(messages.goal_msg(g, self.now_ns() or 0))
        self.emit_event("goal", f"{g.describe()} goal={g.version}")

    def on_obstacles(self, rx: Received) -> None:
        """A new obstacle set for the next solve, or a refusal that keeps the set in use."""
        s = self._snapshot
        try:
            new = obstacle_msgs.accept_markers(rx.msg, variant=self.params.variant,
                                               base_pose=None if s is None else s.base_pose,
                                               q=None if s is None else s.q)
            self.core.set_obstacles(new)
        except (MessageError, ConfigError) as exc:
            reason = f"{exc}; still avoiding {obstacle_msgs.describe(self.obstacles)}"
            self.log(f"{self.name}: obstacles refused: {reason}")
            self.emit_event("obstacles_rejected", f"{self.name}: {reason}")
            self._report_now("obstacles", diag.WARN, reason)
            return
        self.obstacles = new
        self.out_obstacles.put(obstacle_msgs.markers_msg(new, self.now_ns() or 0))
        self.log(f"{self.name}: obstacles now {obstacle_msgs.describe(new)}")
        self.emit_event("obstacles", f"{self.name}: {obstacle_msgs.describe(new)}")
        self._report_now("obstacles", diag.OK, f"avoiding {obstacle_msgs.describe(new)} (from obstacles)")


def _percentiles(name: str, values) -> dict[str, str]:
    """``{name_p50: .., name_p99: ..}`` of the recent values (the node's own latency figures)."""
    if not values:
        return {}
    a = np.fromiter(values, float)
    return {f"{name}_p50": f"{np.percentile(a, 50):.0f}", f"{name}_p99": f"{np.percentile(a, 99):.0f}"}
