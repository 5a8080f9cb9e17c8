"""The planner node as a real process, a test session feeding it robot states and references.

What is checked, each against facts computed here independently of the planner:
- a state and a reference give one command answering that state (its state stamp), inside U,
  that lowers the tracking cost of eq. (13) when applied through the exact kinematics
  (forward kinematics of the integrated configuration, not the NMPC's Euler model), and its
  solver statistics and predicted path;
- lockstep: only snapshots at the control instants are acted on, ``now`` is the ``clock``;
- a stale state yields no command and a diagnostics message saying why;
- a NaN reference (dropped by the runtime) and an out-of-box reference (rejected by the
  planner) leave the previous goal in place; a new reference mid-run is used from the next period.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from mmpc.model.pose import rot_from_quat, rot_z, rot_zyx, vec9
from mmpc.model.robot import cached_robot
from mmpc.model.scenarios import load_scenarios
from mmpc.msgs import codec
from mmpc.planner.core import Goal, stage_cost
from mmpc.planner.messages import reference_msg
from mmpc.runtime import diagnostics as diag
from mmpc.runtime.testing import diagnostics_values

pytestmark = pytest.mark.slow

ROBOT = cached_robot("paper")
TAU_S = 0.15
TAU_NS = 150_000_000
SEC = 1_000_000_000
READY_S = 600.0  # first build of the solver may compile C code (cached afterwards)


# --------------------------------------------------------------------------- helpers
def robot_state_msg(stamp_ns: int, base_pose, q):
    p, R = ROBOT.fk_world_ee(base_pose, q)
    return codec.new("mmpc_msgs/msg/RobotState", header=codec.header(stamp_ns, "odom"),
                     base_pose=np.asarray(base_pose, float), base_covariance=np.eye(3).reshape(9) * 1e-6,
                     q=np.asarray(q, float), qdot=np.zeros(7), p_world_ee=p, theta_world_ee=vec9(R))


def clock_msg(t_ns: int):
    return codec.new("rosgraph_msgs/msg/Clock", clock=codec.ns_to_time(t_ns))


def integrate(base_pose, q, u, qdot, tau_s=TAU_S, substeps=50):
    """The true motion over tau under a held command: eq. (1) integrated finely, q + tau qdot."""
    x, y, yaw = (float(v) for v in base_pose)
    h = tau_s / substeps
    for _ in range(substeps):
        c, s = math.cos(yaw + 0.5 * h * u[2]), math.sin(yaw + 0.5 * h * u[2])
        x, y, yaw = x + h * (c * u[0] - s * u[1]), y + h * (s * u[0] + c * u[1]), yaw + h * u[2]
    return np.array([x, y, yaw]), np.asarray(q, float) + tau_s * np.asarray(qdot, float)


def tracking_cost(base_pose, q, goal: Goal) -> float:
    p, R = ROBOT.fk_world_ee(base_pose, q)
    return stage_cost(p, R, goal)


def in_U(msg) -> bool:
    omega = ROBOT.H @ np.asarray(msg.base_twist, float)
    qdot = np.asarray(msg.joint_velocities, float)
    return bool(np.max(np.abs(omega)) <= ROBOT.omega_max_rad_s * (1 + 1e-9)
                and np.all(np.abs(qdot) <= ROBOT.qdot_max_rad_s * (1 + 1e-9)))


def answer(session, state_stamp_ns: int, timeout=30.0):
    """The command and the solver statistics answering the state stamped ``state_stamp_ns``."""
    match = lambda rx: codec.time_to_ns(rx.msg.state_stamp) == state_stamp_ns  # noqa: E731
    cmd = session.wait_for("cmd", timeout, match)
    stats = session.wait_for("solver_stats", timeout, match)
    return cmd, stats


def planner_status(session, what: str, predicate=lambda st: True, timeout=10.0):
    return session.wait_for_diagnostics(lambda st: st.name == f"planner: {what}" and predicate(st), timeout)


def subscribe_outputs(session):
    for t in ("cmd", "solver_stats", "predicted_path", "events", "diagnostics"):
        session.subscribe(t)


def goal_of_scenario(n: int) -> Goal:
    s = load_scenarios()[n]
    return Goal(s.p_ref, s.R_ref, f"scenario {n}", 0)


# --------------------------------------------------------------------------- tests
def test_answers_a_state_with_a_command_in_U_that_lowers_the_cost(start_node, test_session):
    subscribe_outputs(test_session)
    # without the latency compensation, so that x_0 of the predicted path is the measured state
    # exactly (the compensation is tested in test_planner_core). Scenario 3: a goal the arm can reach
    # without contact (scenario 2's cannot, README "Reachability": there, with the collision rows and
    # their terminal weight, the optimal cost rose at the third period: 600, 499, 858, 771)
    start_node("planner", params={"scenario": 3, "latency_compensation": False}, ready_timeout_s=READY_S)
    s = load_scenarios()[3]
    goal = goal_of_scenario(3)
    base, q = s.initial_base_pose, s.initial_q
    costs = [tracking_cost(base, q, goal)]
    stats_cost, latencies_ms = [], []
    for k in range(4):
        stamp = time.time_ns()
        test_session.publish("robot_state", robot_state_msg(stamp, base, q))
        cmd, stats = answer(test_session, stamp)
        latencies_ms.append((cmd.receive_ns - stamp) * 1e-6)
        assert in_U(cmd.msg), (cmd.msg.base_twist, cmd.msg.joint_velocities)
        assert cmd.msg.fallback == codec.msg_class("mmpc_msgs/msg/Command").FALLBACK_NONE
        assert cmd.msg.header.frame_id == "base_link"
        assert codec.time_to_ns(stats.msg.header.stamp) == codec.time_to_ns(cmd.msg.header.stamp)
        assert stats.msg.status == 0 and stats.msg.iterations >= 1 and stats.msg.solve_time_s > 0
        p, R = ROBOT.fk_world_ee(base, q)
        assert stats.msg.position_error_m == pytest.approx(np.linalg.norm(p - goal.p_world_ee), rel=1e-9)
        assert stats.msg.orientation_error == pytest.approx(3 - np.trace(R @ goal.R_world_ee.T), abs=1e-9)
        stats_cost.append(stats.msg.cost)
        p_last = p
        base, q = integrate(base, q, cmd.msg.base_twist, cmd.msg.joint_velocities)
        costs.append(tracking_cost(base, q, goal))
        time.sleep(TAU_S)  # the next control instant
    print(f"tracking cost {costs}, optimal cost {stats_cost}, state-to-command latency ms {latencies_ms}")
    assert all(b < a for a, b in zip(costs, costs[1:])), costs
    assert all(b < a for a, b in zip(stats_cost, stats_cost[1:])), stats_cost
    # the predicted path: N + 1 poses in odom from the measured end-effector position
    path = test_session.wait_for("predicted_path", 5.0,
                                 lambda rx: rx.msg.poses and codec.time_to_ns(rx.msg.poses[0].header.stamp) == stamp)
    assert path.msg.header.frame_id == "odom" and len(path.msg.poses) == 6
    p0 = path.msg.poses[0].pose.position
    np.testing.assert_allclose([p0.x, p0.y, p0.z], p_last, atol=1e-9)  # x_0 = the measured state
    assert [codec.time_to_ns(ps.header.stamp) - stamp for ps in path.msg.poses] == [k * TAU_NS for k in range(6)]


def test_lockstep_acts_on_control_instants_only(start_node, test_session):
    subscribe_outputs(test_session)
    start_node("planner", params={"scenario": 1}, timing="lockstep", ready_timeout_s=READY_S)
    s = load_scenarios()[1]
    t0 = 10 * SEC
    # instant, between instants (50 ms later: not acted on), next instant
    for t in (t0, t0 + 50_000_000, t0 + TAU_NS):
        test_session.publish("clock", clock_msg(t))
        test_session.publish("robot_state", robot_state_msg(t, s.initial_base_pose, s.initial_q))
        if t != t0 + 50_000_000:
            cmd, _ = answer(test_session, t)
            assert codec.time_to_ns(cmd.msg.header.stamp) == t  # sim time: now = the clock = the stamp
    # stale against the clock: the clock runs 2 s ahead of the next snapshot's stamp
    t_stale = t0 + 2 * TAU_NS
    test_session.publish("clock", clock_msg(t_stale + 2 * SEC))
    # zenoh keeps no order across topics: wait until the planner's clock shows that sample
    # (its diagnostics are stamped with its clock) before the state comes
    test_session.wait_for("diagnostics", 10.0, lambda rx: rx.stamp_ns >= t_stale + 2 * SEC)
    test_session.publish("robot_state", robot_state_msg(t_stale, s.initial_base_pose, s.initial_q))
    st = planner_status(test_session, "state", lambda st: st.level == diag.WARN)
    assert "2.000 s old" in st.message
    stamps = [codec.time_to_ns(rx.msg.state_stamp) for rx in test_session.subscribe("cmd").drain()]
    assert stamps == [], stamps  # both answers were consumed above; none came for 50 ms nor for the stale one


def test_stale_state_yields_no_command_and_diagnostics(start_node, test_session):
    subscribe_outputs(test_session)
    start_node("planner", params={"scenario": 1, "max_state_age_s": 0.3}, ready_timeout_s=READY_S)
    s = load_scenarios()[1]
    old = time.time_ns() - SEC  # a state one second old
    test_session.publish("robot_state", robot_state_msg(old, s.initial_base_pose, s.initial_q))
    st = planner_status(test_session, "state", lambda st: st.level == diag.WARN and "old" in st.message)
    assert "> max_state_age_s 0.300 s" in st.message and "no command" in st.message
    assert int(diagnostics_values(st)["skipped.stale"]) == 1
    # a fresh state is answered, and nothing ever answered the stale one
    fresh = time.time_ns()
    test_session.publish("robot_state", robot_state_msg(fresh, s.initial_base_pose, s.initial_q))
    answer(test_session, fresh)
    stamps = [codec.time_to_ns(rx.msg.state_stamp) for rx in test_session.subscribe("cmd").drain()]
    assert old not in stamps


def wait_for_goal_event(test_session, version: int):
    """The planner's ``goal ... goal=<version>`` event (version 0 is announced at start)."""
    return test_session.wait_for("events", 10.0, lambda rx: rx.msg.data.startswith("goal ")
                                 and rx.msg.data.endswith(f"goal={version}"))


def test_planner_announces_its_goal_latched_on_goal_active(start_node, test_session):
    start_node("planner", params={"scenario": 3}, timing="lockstep", ready_timeout_s=READY_S)
    goal3 = goal_of_scenario(3)
    time.sleep(0.5)  # subscribed after the planner published: the sample comes from the latched `get`
    first = test_session.wait_for("goal/active", 10.0)
    p = first.msg.pose.position
    assert [p.x, p.y, p.z] == pytest.approx(goal3.p_world_ee.tolist(), abs=1e-12)
    p_new, R_new = np.array([1.0, 0.5, 0.9]), rot_zyx(0.3, 0.2, 0.1)
    test_session.publish("reference", reference_msg(1, p_new, R_new))
    assert "goal=1" in wait_for_goal_event(test_session, 1).msg.data
    rx = test_session.wait_for("goal/active", 10.0, lambda rx: abs(rx.msg.pose.position.x - 1.0) < 1e-12)
    q = rx.msg.pose.orientation
    assert np.allclose(rot_from_quat([q.x, q.y, q.z, q.w]), R_new, atol=1e-9)


def test_bad_references_are_rejected_and_the_previous_goal_kept(start_node, test_session):
    subscribe_outputs(test_session)
    start_node("planner", params={"scenario": 1}, timing="lockstep", ready_timeout_s=READY_S)
    s = load_scenarios()[1]
    p_a, R_a = np.array([1.0, 0.5, 0.9]), rot_zyx(0.3, 0.2, 0.1)
    test_session.publish("reference", reference_msg(1, p_a, R_a))
    assert "p=[1, 0.5, 0.9]" in wait_for_goal_event(test_session, 1).msg.data
    # NaN: the runtime drops it (non_finite) and says so on the inputs status
    nan_ref = reference_msg(2, [math.nan, 0.0, 0.5], np.eye(3))
    test_session.publish("reference", nan_ref)
    st = planner_status(test_session, "inputs", lambda st: "non_finite" in st.message)
    assert "reference" in st.message
    # outside the end-effector box (z above 1.43 m): rejected by the planner with the reason
    test_session.publish("reference", reference_msg(3, [0.0, 0.0, 1.6], np.eye(3)))
    ev = test_session.wait_for_event("goal_rejected", 10.0)
    assert "z=1.6 m not in [0.4, 1.43]" in ev.msg.data
    st = planner_status(test_session, "goal", lambda st: st.level == diag.WARN)
    assert "outside the end-effector box" in st.message and "keeping the goal p=[1, 0.5, 0.9]" in st.message
    # a quaternion far from unit norm: rejected
    bad_q = reference_msg(4, [0.0, 0.0, 0.8], np.eye(3))
    bad_q.pose.orientation.w = 0.5
    test_session.publish("reference", bad_q)
    assert "quaternion norm 0.5" in test_session.wait_for_event("goal_rejected", 10.0).msg.data
    # the goal used is still A
    t = 5 * SEC
    test_session.publish("clock", clock_msg(t))
    test_session.publish("robot_state", robot_state_msg(t, s.initial_base_pose, s.initial_q))
    _, stats = answer(test_session, t)
    p, R = ROBOT.fk_world_ee(s.initial_base_pose, s.initial_q)
    assert stats.msg.position_error_m == pytest.approx(np.linalg.norm(p - p_a), rel=1e-9)
    assert stats.msg.orientation_error == pytest.approx(3 - np.trace(R @ R_a.T), abs=1e-9)


def test_new_reference_mid_run_is_used_from_the_next_period(start_node, test_session):
    subscribe_outputs(test_session)
    start_node("planner", params={"scenario": 1}, timing="lockstep", ready_timeout_s=READY_S)
    s = load_scenarios()[1]
    goal1 = goal_of_scenario(1)
    base, q = s.initial_base_pose, s.initial_q
    p_new, R_new = np.array([1.5, -0.5, 1.0]), rot_z(0.5)
    errors = []
    for k in range(5):
        t = k * TAU_NS
        if k == 3:  # between instants 2 and 3 a user sends a new goal
            test_session.publish("reference", reference_msg(t - TAU_NS // 2, p_new, R_new))
            wait_for_goal_event(test_session, 1)
        test_session.publish("clock", clock_msg(t))
        test_session.publish("robot_state", robot_state_msg(t, base, q))
        cmd, stats = answer(test_session, t)
        p, _ = ROBOT.fk_world_ee(base, q)
        errors.append((stats.msg.position_error_m, np.linalg.norm(p - goal1.p_world_ee), np.linalg.norm(p - p_new)))
        base, q = integrate(base, q, cmd.msg.base_twist, cmd.msg.joint_velocities)
    for k, (reported, to_old, to_new) in enumerate(errors):
        assert reported == pytest.approx(to_old if k < 3 else to_new, rel=1e-9), (k, errors)
