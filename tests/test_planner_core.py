"""PlannerCore without zenoh: goal validation, when it acts, deadline misses, convergence, U guard.

The NMPC is replaced here by a stand-in controller (defined in this file) whose answers the
test chooses, so that each rule of the core is checked on its own; the real NMPC in the loop
is exercised by tests/test_planner_node.py.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from mmpc.errors import ConfigError
from mmpc.model.pose import quat_from_rot, rot_x, rot_z, rot_zyx, vec9
from mmpc.model.robot import cached_robot
from mmpc.model.scenarios import load_scenarios
from mmpc.nmpc import Status
from mmpc.planner.core import PlannerCore, PlannerStep, Skipped, StateSnapshot, \
    goal_from_params, stage_cost
from mmpc.planner.params import ConvergenceParams, GoalPose, PlannerParams

TAU_NS = 150_000_000


@dataclass
class StandInResult:
    u: np.ndarray
    qdot: np.ndarray
    fallback: str = "none"
    solve_time_s: float = 0.002
    status: int = 0
    status_text: str = "ok"
    iterations: int = 1
    cost: float = 1.0
    backend: str = "stand-in"
    predicted_p_world_ee: np.ndarray = field(default_factory=lambda: np.zeros((6, 3)))
    predicted_R_world_ee: np.ndarray = field(default_factory=lambda: np.tile(np.eye(3), (6, 1, 1)))


@dataclass
class StandIn:
    """A controller whose next answer is set by the test; it records what it was asked."""

    answer: StandInResult = field(default_factory=lambda: StandInResult(np.zeros(3), np.zeros(7)))
    calls: list = field(default_factory=list)

    def solve(self, measured, reference):
        self.calls.append((measured, reference))
        return self.answer


def make_core(**changes) -> tuple[PlannerCore, StandIn]:
    params = replace(PlannerParams(), **changes)
    ctrl = StandIn()
    return PlannerCore(params, controller=ctrl), ctrl


@functools.lru_cache(maxsize=None)
def _start(scenario: int):
    s = load_scenarios()[scenario]
    return s, cached_robot("paper").fk_world_ee(s.initial_base_pose, s.initial_q)


def snapshot(stamp_ns: int, scenario: int = 1, R=None, p=None) -> StateSnapshot:
    """The scenario's start as a snapshot stamped ``stamp_ns`` (pose from the exact FK)."""
    s, (p_fk, R_fk) = _start(scenario)
    return StateSnapshot.from_pose(stamp_ns, s.initial_base_pose, s.initial_q,
                                   p_fk if p is None else p, R_fk if R is None else R)


# --------------------------------------------------------------------------- the first goal
def test_first_goal_is_the_scenarios_reference():
    core, _ = make_core(scenario=3)
    s = load_scenarios()[3]
    np.testing.assert_allclose(core.goal.p_world_ee, [0, 0, 0.5])
    np.testing.assert_allclose(core.goal.R_world_ee, rot_zyx(0, math.pi / 2, 0), atol=1e-15)
    assert core.goal.version == 0 and "scenario 3" in core.goal.source
    np.testing.assert_allclose(core.goal.R_world_ee, s.R_ref)


def test_explicit_goal_and_launch_scenario_take_precedence():
    params = PlannerParams(scenario=1, goal=GoalPose((1.0, -1.0, 0.9), (0.5, 0.0, 0.0)))
    g = goal_from_params(params, {"id": 4})
    np.testing.assert_allclose(g.p_world_ee, [1, -1, 0.9])
    np.testing.assert_allclose(g.R_world_ee, rot_z(0.5), atol=1e-15)
    g = goal_from_params(PlannerParams(scenario=1), {"id": 4})
    np.testing.assert_allclose(g.R_world_ee, rot_zyx(0, math.pi, 0), atol=1e-15)
    g = goal_from_params(PlannerParams(), {"id": None, "reference_pose_zyx": [0.5, 0, 1.0, "pi/2", 0, 0]})
    np.testing.assert_allclose(g.R_world_ee, rot_z(math.pi / 2), atol=1e-15)
    assert g.source == "launch scenario"
    assert goal_from_params(PlannerParams(scenario=5), {"id": None}).source == "scenario 5"


def test_first_goal_outside_the_box_is_a_config_error():
    with pytest.raises(ConfigError, match=r"goal.p_world_m\[2\]': 2.0 m is outside the end-effector box \[0.4, 1.43\]"):
        PlannerParams(goal=GoalPose((0.0, 0.0, 2.0)))
    with pytest.raises(ConfigError, match="unknown scenario 9"):
        make_core(scenario=9)


# --------------------------------------------------------------------------- references
def test_valid_reference_replaces_the_goal_and_is_projected():
    core, _ = make_core()
    R = rot_x(0.3)
    v = core.set_reference([1.0, 0.5, 0.8], R_world_ee=R + 1e-5)  # within the tolerance of a rotation
    assert v.accepted, v.reason
    assert core.goal.version == 1 and core.goal.source == "reference topic"
    np.testing.assert_allclose(core.goal.R_world_ee.T @ core.goal.R_world_ee, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(core.goal.R_world_ee, R, atol=1e-4)
    v = core.set_reference([0.0, 0.0, 0.5], quat_xyzw=quat_from_rot(rot_z(1.0)) * 1.005)
    assert v.accepted, v.reason
    np.testing.assert_allclose(core.goal.R_world_ee, rot_z(1.0), atol=1e-12)
    assert core.references_accepted == 2


@pytest.mark.parametrize("kwargs, words", [
    ({"p_world_ee": [math.nan, 0, 0.5], "R_world_ee": np.eye(3)}, "NaN"),
    ({"p_world_ee": [0, 0, 0.5], "quat_xyzw": [0, 0, math.inf, 1]}, "NaN or infinite"),
    ({"p_world_ee": [0, 0, 0.5], "R_world_ee": np.eye(3) * 1.1}, "not a rotation"),
    ({"p_world_ee": [0, 0, 0.5], "R_world_ee": np.diag([1.0, 1.0, -1.0])}, "det R = -1"),
    ({"p_world_ee": [0, 0, 0.5], "quat_xyzw": [0, 0, 0, 0.5]}, "quaternion norm 0.5"),
    ({"p_world_ee": [0, 0, 0.3], "R_world_ee": np.eye(3)}, "z=0.3 m not in [0.4, 1.43]"),
    ({"p_world_ee": [3.5, -4, 1.0], "R_world_ee": np.eye(3)}, "x=3.5 m not in [-3, 3], y=-4 m"),
    ({"p_world_ee": [0, 0, 0.5], "R_world_ee": np.eye(3), "frame_id": "base_link"}, "frame_id 'base_link'"),
])
def test_bad_reference_is_rejected_and_the_goal_kept(kwargs, words):
    core, _ = make_core()
    before = core.goal
    v = core.set_reference(**kwargs)
    assert not v.accepted
    assert words in v.reason and "keeping the goal" in v.reason
    assert core.goal is before and core.references_rejected == 1


# --------------------------------------------------------------------------- when to act
def test_acts_once_per_control_instant_on_the_stamps():
    core, ctrl = make_core()
    t0 = 1_000_000_000
    acted = []
    # a 100 Hz stream of snapshots (stamps on a 10 ms grid), now = the stamp
    for k in range(100):
        stamp = t0 + k * 10_000_000
        out = core.step(snapshot(stamp), now_ns=stamp)
        if isinstance(out, PlannerStep):
            acted.append(stamp)
        else:
            assert out.kind == "not_due"
    assert np.all(np.diff(acted) == TAU_NS)  # every 150 ms exactly: the first snapshot at each instant
    assert acted[0] == t0 and len(ctrl.calls) == len(acted) == 7


def test_missed_instants_keep_the_grid():
    core, _ = make_core()
    core.step(snapshot(0), now_ns=0)
    # the next snapshot only comes 2.5 periods later: acted on, and the grid stays k tau
    assert isinstance(core.step(snapshot(375_000_000), now_ns=375_000_000), PlannerStep)
    assert core.next_instant_ns == 3 * TAU_NS
    assert isinstance(core.step(snapshot(420_000_000), now_ns=420_000_000), Skipped)  # 30 ms early


def test_a_once_a_period_source_with_jitter_is_answered_every_period():
    core, _ = make_core()
    rng = np.random.default_rng(1)
    stamps = [k * TAU_NS + int(j) for k, j in enumerate(rng.uniform(-10e6, 10e6, 50))]  # +-10 ms jitter
    acted = [isinstance(core.step(snapshot(t), now_ns=t), PlannerStep) for t in stamps]
    assert all(acted)
    assert core.next_instant_ns == stamps[0] + 50 * TAU_NS  # the grid did not drift
    # but 20 ms early (more than tau / 10) is before the instant
    t = core.next_instant_ns - 20_000_000
    assert isinstance(core.step(snapshot(t), now_ns=t), Skipped)


def test_stale_or_future_state_is_not_acted_on():
    core, ctrl = make_core()
    limit_ns = 2 * TAU_NS  # the default max_state_age_s = 2 tau
    out = core.step(snapshot(1_000_000_000), now_ns=1_000_000_000 + limit_ns + 1)
    assert isinstance(out, Skipped) and out.kind == "stale"
    assert "0.300 s" in out.reason and "no command" in out.reason
    out = core.step(snapshot(2_000_000_000), now_ns=2_000_000_000 - limit_ns - 1)
    assert isinstance(out, Skipped) and out.kind == "future"
    assert ctrl.calls == []
    # lockstep: a state ahead of the clock only means the clock sample is late
    lockstep = PlannerCore(core.params, controller=StandIn(), refuse_future=False)
    assert isinstance(lockstep.step(snapshot(2_000_000_000), now_ns=2_000_000_000 - limit_ns - 1), PlannerStep)
    # exactly at the limit is still fresh; a configured limit applies
    assert isinstance(core.step(snapshot(3_000_000_000), now_ns=3_000_000_000 + limit_ns), PlannerStep)
    core, _ = make_core(max_state_age_s=0.05)
    assert isinstance(core.step(snapshot(0), now_ns=60_000_000), Skipped)
    assert core.skipped["stale"] == 1


def test_a_command_whose_state_aged_during_the_solve_is_not_released():
    """Frozen mid-solve (SIGSTOP): on waking the answer's state is older than max_state_age_s
    by the node's clock: dropped and counted; within the limit it is sent."""
    core, ctrl = make_core()
    limit_ns = 2 * TAU_NS
    t = 1_000_000_000
    step = core.step(snapshot(t), now_ns=t)  # fresh when the solve starts
    assert isinstance(step, PlannerStep) and len(ctrl.calls) == 1
    assert core.release_problem(step, now_ns=t + limit_ns) is None      # at the limit: sent
    late = core.release_problem(step, now_ns=t + 850_000_000)           # woken 0.85 s later
    assert isinstance(late, Skipped) and late.kind == "stale_after_solve" and late.stamp_ns == t
    assert "0.850 s" in late.reason and "dropped" in late.reason
    assert core.counters()["skipped.stale_after_solve"] == 1
    # lockstep before the first clock sample: no time to judge by, sent
    assert core.release_problem(step, now_ns=None) is None
    # a configured limit applies
    core, _ = make_core(max_state_age_s=0.05)
    step = core.step(snapshot(0), now_ns=0)
    assert core.release_problem(step, now_ns=40_000_000) is None
    assert core.release_problem(step, now_ns=60_000_000).kind == "stale_after_solve"


def test_feedback_is_the_measured_pose_projected_onto_so3():
    core, ctrl = make_core()
    s = snapshot(0)
    R = s.theta_world_ee.reshape(3, 3, order="F")
    noisy = replace(s, theta_world_ee=vec9(R) + 1e-5 * np.arange(9))
    assert isinstance(core.step(noisy, now_ns=0), PlannerStep)
    measured, (p_ref, R_ref) = ctrl.calls[-1]
    np.testing.assert_allclose(measured.R_world_ee.T @ measured.R_world_ee, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(measured.R_world_ee, R, atol=1e-4)
    np.testing.assert_array_equal(measured.p_world_ee, s.p_world_ee)
    np.testing.assert_array_equal(measured.q, s.q)
    np.testing.assert_array_equal(p_ref, core.goal.p_world_ee)
    # an orientation far from a rotation is refused (no solve)
    bad = replace(s, stamp_ns=TAU_NS, theta_world_ee=2.0 * vec9(R))
    out = core.step(bad, now_ns=TAU_NS)
    assert isinstance(out, Skipped) and out.kind == "bad_state" and len(ctrl.calls) == 1


def test_errors_are_those_of_section_4_at_the_measured_state():
    core, _ = make_core()
    s = snapshot(0)
    out = core.step(s, now_ns=0)
    R = s.theta_world_ee.reshape(3, 3, order="F")
    assert out.position_error_m == pytest.approx(np.linalg.norm(s.p_world_ee - [0, 0, 0.5]))
    assert out.orientation_error == pytest.approx(3.0 - np.trace(R @ rot_z(math.pi).T))
    assert out.orientation_error == pytest.approx(4.0, abs=1e-6)  # scenario 1 starts a half turn away
    # eq. (14)'s 9-vector error: |E^theta|^2 = 2 E^theta (E^theta of eq. 16)
    assert stage_cost(s.p_world_ee, R, core.goal, Q_p=0.0, Q_theta=1.0) == pytest.approx(2 * out.orientation_error)


# --------------------------------------------------------------------------- solver outcomes
def test_deadline_misses_are_counted_and_the_fallback_passed_on():
    core, ctrl = make_core()
    budget = core.params.nmpc.time_budget_s
    ctrl.answer = StandInResult(np.zeros(3), np.zeros(7), fallback="shifted", solve_time_s=budget * 1.5,
                                status=int(Status.TIME_BUDGET), status_text="time budget exceeded")
    out = core.step(snapshot(0), now_ns=0)
    assert out.deadline_miss and out.deadline_misses == 1 and out.fallback == "shifted"
    ctrl.answer = StandInResult(np.array([0.01, 0, 0]), np.zeros(7), solve_time_s=budget * 0.5)
    out = core.step(snapshot(TAU_NS), now_ns=TAU_NS)
    assert not out.deadline_miss and out.deadline_misses == 1 and out.fallback == "none"
    # the NMPC's own verdict counts even when its call returned within the budget
    ctrl.answer = StandInResult(np.zeros(3), np.zeros(7), fallback="zero", solve_time_s=budget * 0.9,
                                status=int(Status.TIME_BUDGET))
    out = core.step(snapshot(2 * TAU_NS), now_ns=2 * TAU_NS)
    assert out.deadline_miss and out.deadline_misses == 2
    assert core.fallbacks == {"none": 1, "shifted": 1, "zero": 1}


def test_a_command_outside_U_never_leaves():
    core, ctrl = make_core()
    robot = cached_robot("paper")
    # at the wheel-speed limit exactly: passes
    u_edge = np.array([robot.omega_max_rad_s * robot.wheel_radius_m, 0.0, 0.0])
    ctrl.answer = StandInResult(u_edge, robot.qdot_max_rad_s.copy())
    out = core.step(snapshot(0), now_ns=0)
    assert out.guard == "" and out.fallback == "none"
    np.testing.assert_array_equal(out.u, u_edge)
    # a hair beyond: replaced by zero, said why
    ctrl.answer = StandInResult(u_edge * 1.001, np.zeros(7))
    out = core.step(snapshot(TAU_NS), now_ns=TAU_NS)
    assert out.fallback == "zero" and "wheel speeds" in out.guard
    np.testing.assert_array_equal(out.u, np.zeros(3))
    ctrl.answer = StandInResult(np.zeros(3), np.r_[0.0, 0.6, np.zeros(5)])
    out = core.step(snapshot(2 * TAU_NS), now_ns=2 * TAU_NS)
    assert out.fallback == "zero" and "joint speeds" in out.guard


def test_a_controller_that_guarantees_U_is_not_checked_again():
    core, ctrl = make_core()
    ctrl.commands_in_U = True  # as mmpc.nmpc.Nmpc declares: its commands are in U by construction
    core = PlannerCore(core.params, controller=ctrl)
    ctrl.answer = StandInResult(np.array([10.0, 0.0, 0.0]), np.zeros(7))
    out = core.step(snapshot(0), now_ns=0)
    assert out.guard == "" and out.fallback == "none"  # the one U check is the NMPC's
    from mmpc.nmpc.controller import Nmpc
    assert Nmpc.commands_in_U


@pytest.mark.parametrize("field_name, value", [("q", np.zeros(6)), ("base_pose", np.zeros(2)),
                                               ("p_world_ee", np.array([0.0, math.nan, 1.0]))])
def test_a_malformed_snapshot_is_refused_once_at_the_boundary(field_name, value):
    core, ctrl = make_core()
    out = core.step(replace(snapshot(0), **{field_name: value}), now_ns=0)
    assert isinstance(out, Skipped) and out.kind == "bad_state" and not ctrl.calls
    assert core.next_instant_ns is None  # not acted on: the next good snapshot is the first instant


def test_the_boundary_hands_the_controller_a_checked_state():
    """The one check of the planner process: the controller gets a CheckedState, which Nmpc does not
    check again (its own check is for other callers' raw MeasuredStates)."""
    from mmpc.nmpc.controller import CheckedState
    core, ctrl = make_core()
    core.step(snapshot(0), now_ns=0)
    (measured, _), = ctrl.calls
    assert isinstance(measured, CheckedState)
    assert measured.q.dtype == float and measured.R_world_ee.shape == (3, 3)


# --------------------------------------------------------------------------- convergence
def _at_goal_snapshot(core: PlannerCore, stamp_ns: int, dp_m: float = 0.0, angle_rad: float = 0.0) -> StateSnapshot:
    s = snapshot(stamp_ns)
    return replace(s, p_world_ee=core.goal.p_world_ee + [dp_m, 0.0, 0.0],
                   theta_world_ee=vec9(core.goal.R_world_ee @ rot_x(angle_rad)))


def test_converged_once_after_the_hold_time_and_rearmed_by_a_new_goal():
    core, _ = make_core(convergence=ConvergenceParams(hold_s=0.45))
    # E^theta = 2 (1 - cos a): 1e-5 at a = 3.16e-3 rad
    steps = [core.step(_at_goal_snapshot(core, k * TAU_NS, dp_m=0.9e-3, angle_rad=3.0e-3), now_ns=k * TAU_NS)
             for k in range(6)]
    newly = [s.newly_converged for s in steps]
    assert newly == [False, False, False, True, False, False]  # 3 tau = 0.45 s after the first one below
    assert [s.converged for s in steps] == [False] * 3 + [True] * 3
    # a new goal re-arms it
    assert core.set_reference([0.5, 0.5, 1.0], R_world_ee=np.eye(3)).accepted
    assert not core.converged
    steps = [core.step(_at_goal_snapshot(core, k * TAU_NS), now_ns=k * TAU_NS) for k in range(6, 11)]
    assert [s.newly_converged for s in steps] == [False, False, False, True, False]


def test_leaving_the_thresholds_restarts_the_hold():
    core, _ = make_core(convergence=ConvergenceParams(hold_s=0.3))
    seq = [(0.0, 0.0), (0.0, 0.0), (1.1e-3, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 4e-3), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)]
    newly = [core.step(_at_goal_snapshot(core, k * TAU_NS, dp, a), now_ns=k * TAU_NS).newly_converged
             for k, (dp, a) in enumerate(seq)]
    # below at 0,1 - out at 2 - below 3,4 - out at 5 (E = 1.6e-5) - below 6,7,8: hold 0.3 s reached at 8
    assert newly == [False] * 8 + [True]


def test_the_command_path_leaves_the_assessment_for_after_the_put():
    """``command`` (what runs before the put) computes no errors and no convergence; ``assess``
    (after it) gives what ``step`` gives, once."""
    core, _ = make_core(convergence=ConvergenceParams(hold_s=0.0))
    twin, _ = make_core(convergence=ConvergenceParams(hold_s=0.0))
    s = _at_goal_snapshot(core, 0)
    raw = core.command(s, now_ns=0)
    assert isinstance(raw, PlannerStep) and not raw.assessed
    assert math.isnan(raw.position_error_m) and math.isnan(raw.orientation_error)
    assert not core.converged and not raw.newly_converged  # convergence waits for the assessment
    done = core.assess(raw)
    ref = twin.step(_at_goal_snapshot(twin, 0), now_ns=0)
    assert done.assessed and done.newly_converged and core.converged
    assert (done.position_error_m, done.orientation_error, done.converged) == \
        (ref.position_error_m, ref.orientation_error, ref.converged)
    assert core.assess(done) is done  # assessing twice changes nothing (no second "converged")


def test_realtime_feedback_is_moved_forward_by_the_measured_latency():
    """The plant runs the last command until the new one arrives: with ``latency_compensation``
    the NMPC gets the measured state with that command held for the median state-to-release
    time plus ``latency_extra_s`` (exact joint and base integration, the pose by the FK);
    the errors stay those at the measured state, and without a recent command nothing moves."""
    from mmpc.nmpc.closed_loop import integrate_base_pose

    params = PlannerParams()
    ctrl = StandIn(answer=StandInResult(np.array([0.02, -0.01, 0.03]), np.linspace(-0.5, 0.5, 7)))
    core = PlannerCore(params, controller=ctrl, latency_compensation=True)
    t = 1_000_000_000
    step = core.step(snapshot(t), now_ns=t)
    assert step.latency_compensation_s == 0.0 and not step.guard  # nothing measured yet
    np.testing.assert_array_equal(ctrl.calls[-1][0].q, snapshot(t).q)
    assert core.release_problem(step, now_ns=t + 10_000_000) is None   # released 10 ms after the stamp
    s1 = snapshot(t + TAU_NS)
    step = core.step(s1, now_ns=t + TAU_NS)
    dt = 0.010 + params.latency_extra_s
    assert step.latency_compensation_s == pytest.approx(dt)
    measured = ctrl.calls[-1][0]
    base1 = integrate_base_pose(s1.base_pose, ctrl.answer.u, dt)
    q1 = s1.q + dt * ctrl.answer.qdot
    p1, R1 = cached_robot("paper").fk_world_ee(base1, q1)
    np.testing.assert_allclose(measured.base_pose, base1, atol=1e-12)
    np.testing.assert_allclose(measured.q, q1, atol=1e-12)
    np.testing.assert_allclose(measured.p_world_ee, p1, atol=1e-9)
    np.testing.assert_allclose(measured.R_world_ee, R1, atol=1e-9)
    np.testing.assert_array_equal(step.p_world_ee_measured, s1.p_world_ee)  # the errors: at the measured state
    # the last command answered a state more than 1.5 tau old (the plant's watchdog stops it): none held
    core.release_problem(step, now_ns=t + TAU_NS + 10_000_000)
    step = core.step(snapshot(t + 3 * TAU_NS), now_ns=t + 3 * TAU_NS)
    assert step.latency_compensation_s == 0.0
    np.testing.assert_array_equal(ctrl.calls[-1][0].q, snapshot(t).q)
    # lockstep (the default of the core): the plant waits for the command, no compensation
    core, ctrl = make_core()
    step = core.step(snapshot(t), now_ns=t)
    core.release_problem(step, now_ns=t + 10_000_000)
    assert core.step(snapshot(t + TAU_NS), now_ns=t + TAU_NS).latency_compensation_s == 0.0
