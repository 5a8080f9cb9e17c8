"""The planner's messages: what a PlannerStep becomes on the wire, and RobotState / PoseStamped back."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from mmpc.model.pose import quat_from_rot, rot_from_quat, rot_x, rot_zyx, vec9
from mmpc.msgs import codec
from mmpc.planner import messages
from mmpc.planner.core import PlannerStep


def _step(**changes) -> PlannerStep:
    R = [rot_x(0.1 * k) for k in range(6)]
    base = dict(state_stamp_ns=12_300_000_000, u=np.array([0.01, -0.02, 0.03]), qdot=np.arange(7) * 0.01,
                fallback="shifted", backend="rti", status=2, status_text="time budget", iterations=1,
                solve_time_s=0.004, cost=12.5, position_error_m=0.2, orientation_error=0.5, deadline_miss=True,
                deadline_misses=3, converged=False, newly_converged=False, goal_version=1, R_world_ee_measured=R[0],
                result=SimpleNamespace(predicted_p_world_ee=np.arange(18.0).reshape(6, 3),
                                       predicted_R_world_ee=np.stack(R)))
    base.update(changes)
    return PlannerStep(**base)


def _roundtrip(msg):
    return codec.decode(codec.encode(msg), msg.__msgtype__)


def test_command_and_stats_carry_the_state_stamp_and_the_fallback():
    step = _step()
    cmd = _roundtrip(messages.command_msg(step, 12_310_000_000))
    assert codec.time_to_ns(cmd.state_stamp) == step.state_stamp_ns
    assert codec.time_to_ns(cmd.header.stamp) == 12_310_000_000 and cmd.header.frame_id == "base_link"
    np.testing.assert_array_equal(cmd.base_twist, step.u)
    np.testing.assert_array_equal(cmd.joint_velocities, step.qdot)
    assert cmd.fallback == cmd.FALLBACK_SHIFTED
    st = _roundtrip(messages.solver_stats_msg(step, 12_310_000_000))
    assert codec.time_to_ns(st.state_stamp) == step.state_stamp_ns
    assert (st.backend, st.status, st.iterations, st.deadline_misses, st.fallback) == ("rti", 2, 1, 3, 1)
    assert st.cost == 12.5 and st.solve_time_s == 0.004 and not st.converged


def test_no_cost_is_sent_as_minus_one_not_nan():
    st = messages.solver_stats_msg(_step(cost=math.nan, fallback="zero"), 0)
    assert st.cost == messages.NO_COST == -1.0 and st.fallback == 2
    assert codec.find_non_finite(st) is None  # receivers drop messages with NaN


def test_path_has_the_horizon_in_odom_stamped_k_tau_after_the_state():
    step = _step()
    path = _roundtrip(messages.path_msg(step, 1, 150_000_000))
    assert path.header.frame_id == "odom" and len(path.poses) == 6
    for k, ps in enumerate(path.poses):
        assert codec.time_to_ns(ps.header.stamp) == step.state_stamp_ns + k * 150_000_000
        p, o = ps.pose.position, ps.pose.orientation
        np.testing.assert_allclose([p.x, p.y, p.z], step.predicted_p_world_ee[k])
        np.testing.assert_allclose(rot_from_quat([o.x, o.y, o.z, o.w]), step.predicted_R_world_ee[k], atol=1e-12)


def test_inputs_from_robot_state_and_pose_stamped():
    R = rot_zyx(0.3, -0.2, 0.1)
    msg = codec.new("mmpc_msgs/msg/RobotState", header=codec.header(5_000_000_007, "odom"),
                    base_pose=[1.0, 2.0, 0.5], q=np.arange(7) * 0.1, p_world_ee=[0.1, 0.2, 0.9], theta_world_ee=vec9(R))
    snap = messages.snapshot_from_msg(_roundtrip(msg))
    assert snap.stamp_ns == 5_000_000_007
    np.testing.assert_array_equal(snap.theta_world_ee, vec9(R))
    np.testing.assert_array_equal(snap.q, np.arange(7) * 0.1)
    ref = _roundtrip(messages.reference_msg(7, [0.5, 0.0, 1.0], R, frame_id="world"))
    f = messages.reference_fields(ref)
    assert f["frame_id"] == "world"
    np.testing.assert_allclose(f["quat_xyzw"], quat_from_rot(R))
    np.testing.assert_allclose(f["p_world_ee"], [0.5, 0.0, 1.0])


def test_status_text_begins_with_the_status_it_goes_with():
    from mmpc.nmpc.backends import Status
    from mmpc.planner.messages import status_text
    from mmpc.planner.progress import HELD_STATUS

    assert status_text(Status.SOLVED, "iteration budget (4 iterations)") == "solved: iteration budget (4 iterations)"
    assert status_text(Status.TIME_BUDGET, "time budget") == "time_budget: time budget"
    assert status_text(HELD_STATUS, "not solved").startswith("held: ")
    assert status_text(42, "") == "status 42"
