"""The estimator node as a process: fed synthetic sensor streams over zenoh, it publishes the
state of the ground truth within the localisation error, rejects bad joint states and says
so on diagnostics, and goes stale and recovers.

The node runs in lockstep timing: this test publishes ``clock`` and so owns the node's time,
which makes the runs fast (no waiting for the wall clock) and reproducible.
"""
from __future__ import annotations

import numpy as np
import pytest

from mmpc.estimator.core import Rejection
from mmpc.estimator.synthetic import PlanarTruthFK as PlanarTruth, joint_states, simulate_drive
from mmpc.model.pose import quat_from_rot, rot_from_quat, rot_z
from mmpc.model.robot import cached_robot
from mmpc.msgs import codec
from mmpc.runtime.testing import diagnostics_values

ROBOT = cached_robot("paper")
SEC = 1_000_000_000
pytestmark = pytest.mark.slow


def clock_msg(t_ns: int):
    return codec.new("rosgraph_msgs/msg/Clock", clock=codec.ns_to_time(t_ns))


def js_msg(stamp_ns, names, position, velocity):
    return codec.new("sensor_msgs/msg/JointState", header=codec.header(stamp_ns, ""), name=list(names),
                     position=np.asarray(position, float), velocity=np.asarray(velocity, float),
                     effort=np.zeros(len(names)))


def fix_msg(stamp_ns, z, std_xy=0.01, std_yaw=np.radians(0.5)):
    cov = np.zeros((6, 6))
    cov[0, 0] = cov[1, 1] = std_xy ** 2
    cov[2, 2] = cov[3, 3] = cov[4, 4] = 1e-12
    cov[5, 5] = std_yaw ** 2
    q = quat_from_rot(rot_z(z[2]))
    return codec.new("geometry_msgs/msg/PoseWithCovarianceStamped", header=codec.header(stamp_ns, "odom"),
                     pose=codec.new("geometry_msgs/msg/PoseWithCovariance",
                                    pose=codec.new("geometry_msgs/msg/Pose",
                                                   position=codec.new("geometry_msgs/msg/Point",
                                                                      x=float(z[0]), y=float(z[1]),
                                                                      z=ROBOT.base_height_m),
                                                   orientation=codec.new("geometry_msgs/msg/Quaternion",
                                                                         x=q[0], y=q[1], z=q[2], w=q[3])),
                                    covariance=cov.reshape(36)))


def play(session, drive, samples, upto_ns=None):
    """Publish clock, the fixes that have arrived, then the joint state, for each sample."""
    by_stamp = {s.stamp_ns: s for s in samples}
    for kind, s in drive.events():
        if upto_ns is not None and (s.arrival_ns if kind == "fix" else s.stamp_ns) > upto_ns:
            break
        if kind == "fix":
            session.publish("base_pose_fix", fix_msg(s.stamp_ns, s.z))
        else:
            j = by_stamp[s.stamp_ns]
            session.publish("clock", clock_msg(j.stamp_ns))
            session.publish("joint_states", js_msg(j.stamp_ns, j.names, j.position, j.velocity))


def estimator_status(session, predicate, timeout=5.0):
    return session.wait_for_diagnostics(lambda st: st.name == "estimator: estimator" and predicate(st), timeout)


def test_node_publishes_the_ground_truth_state_within_the_localisation_error(start_node, test_session):
    start_node("estimator", timing="lockstep")
    for topic in ("robot_state", "ee_pose", "odom", "tf", "tf_static"):
        test_session.subscribe(topic)
    drive = simulate_drive(ROBOT.H, duration_s=15.0, seed=31, fix_latency_s=0.1)
    samples = joint_states(drive, ROBOT.arm_joint_names, ROBOT.wheel_joint_names)
    play(test_session, drive, samples)
    # every joint state after the first fix is answered, in order, with exactly its stamp
    stamps = [s.stamp_ns for s in samples]
    first = stamps.index(drive.fixes[0].arrival_ns)
    states = test_session.collect("robot_state", len(stamps) - first, timeout=60.0)
    assert [codec.time_to_ns(rx.msg.header.stamp) for rx in states] == stamps[first:]
    ee = test_session.collect("ee_pose", len(states), timeout=10.0)
    odom = test_session.collect("odom", len(states), timeout=10.0)
    tf = test_session.collect("tf", len(states), timeout=10.0)
    truth = PlanarTruth()
    by_stamp = {s.stamp_ns: s for s in samples}
    d2 = []
    for rs, pe, od, t in zip(states, ee, odom, tf):
        stamp = codec.time_to_ns(rs.msg.header.stamp)
        assert stamp == codec.time_to_ns(pe.msg.header.stamp) == codec.time_to_ns(od.msg.header.stamp) \
            == codec.time_to_ns(t.msg.transforms[0].header.stamp)
        j = by_stamp[stamp]
        p_true, R_true = truth.ee_pose(j.pose_true, j.q_true)
        e = rs.msg.p_world_ee - p_true
        assert abs(e[2]) < 1e-9
        # the end-effector error comes from the base pose error only: J P J^T bounds it
        P = rs.msg.base_covariance.reshape(3, 3)
        x, y = rs.msg.base_pose[:2]
        J = np.array([[1.0, 0.0, -(rs.msg.p_world_ee[1] - y)], [0.0, 1.0, rs.msg.p_world_ee[0] - x]])
        d2.append(e[:2] @ np.linalg.solve(J @ P @ J.T, e[:2]))
        R = rs.msg.theta_world_ee.reshape(3, 3, order="F")
        angle = np.arccos(np.clip((np.trace(R @ R_true.T) - 1) / 2, -1, 1))
        assert angle < 4 * np.sqrt(P[2, 2]) + 1e-6
        np.testing.assert_array_equal(rs.msg.q, j.q_true)
        o = pe.msg.pose
        np.testing.assert_allclose([o.position.x, o.position.y, o.position.z], rs.msg.p_world_ee, atol=1e-12)
        np.testing.assert_allclose(rot_from_quat([o.orientation.x, o.orientation.y, o.orientation.z,
                                                  o.orientation.w]), R, atol=1e-9)
        np.testing.assert_allclose([od.msg.pose.pose.position.x, od.msg.pose.pose.position.y], rs.msg.base_pose[:2])
    d2 = np.array(d2)
    assert np.mean(d2 > 13.8) < 0.01                  # 2 dof: 99.9 % quantile 13.8
    assert np.sqrt(np.mean(np.sum((np.array([rs.msg.p_world_ee for rs in states])
                                   - np.array([truth.ee_pose(by_stamp[codec.time_to_ns(rs.msg.header.stamp)].pose_true,
                                                             by_stamp[codec.time_to_ns(rs.msg.header.stamp)].q_true)[0]
                                               for rs in states])) ** 2, axis=1))) < 0.01
    static = test_session.wait_for("tf_static", timeout=5.0)
    assert {t.child_frame_id for t in static.msg.transforms} == {"odom", "wam_base", "ee_link"}
    status = estimator_status(test_session, lambda st: True)
    values = diagnostics_values(status)
    assert int(values["fixes_accepted"]) > 140 and float(values["joint_state_to_robot_state_us_p50"]) > 0


def test_node_rejects_bad_joint_states_and_reports_them(start_node, test_session):
    start_node("estimator", timing="lockstep")
    test_session.subscribe("robot_state")
    drive = simulate_drive(ROBOT.H, duration_s=1.0, seed=32, fix_latency_s=0.0)
    samples = joint_states(drive, ROBOT.arm_joint_names, ROBOT.wheel_joint_names)
    play(test_session, drive, samples)
    last = samples[-1]
    test_session.collect("robot_state", len(samples), timeout=20.0)
    t = last.stamp_ns
    bad = [
        js_msg(t, last.names, last.position, last.velocity),                # repeated stamp (the core's check)
        js_msg(t + 10_000_000, last.names[:-1], last.position[:-1], last.velocity[:-1]),             # count
        js_msg(t + 20_000_000, last.names[:-1] + ("elbow",), last.position, last.velocity),         # names
        js_msg(t + 30_000_000, last.names, np.where(np.arange(11) == 2, np.nan, last.position), last.velocity),
        js_msg(t + 40_000_000, last.names, last.position, last.velocity[:3]),                         # lengths
        js_msg(t - 500_000_000, last.names, last.position, last.velocity),   # backwards (the runtime's check)
        js_msg(t + 1000 * 10**9, last.names, last.position, last.velocity),  # future (the runtime's check): not
    ]                                                                         # remembered, the good one passes
    for m in bad:
        test_session.publish("joint_states", m)
    good = t + 50_000_000
    test_session.publish("clock", clock_msg(good))
    test_session.publish("joint_states", js_msg(good, last.names, last.position, last.velocity))
    rx = test_session.wait_for("robot_state", timeout=10.0)
    assert codec.time_to_ns(rx.msg.header.stamp) == good           # the bad ones got no answer
    expected = [Rejection.JOINT_COUNT, Rejection.JOINT_NAMES, Rejection.LENGTHS, Rejection.STAMP]
    status = estimator_status(test_session, lambda st: all("rejected " + r in diagnostics_values(st) for r in expected))
    values = diagnostics_values(status)
    assert values["rejected " + Rejection.JOINT_COUNT] == "1"
    assert values["rejected " + Rejection.JOINT_NAMES] == "1"
    assert values["rejected " + Rejection.LENGTHS] == "1"
    assert values["rejected " + Rejection.STAMP] == "1"
    inputs = test_session.wait_for_diagnostics(lambda st: st.name == "estimator: inputs"
                                               and "joint_states/stamp_backwards" in diagnostics_values(st)
                                               and "joint_states/stamp_future" in diagnostics_values(st))
    iv = diagnostics_values(inputs)
    assert iv["joint_states/non_finite"] == "1" and iv["joint_states/stamp_backwards"] == "1"
    assert iv["joint_states/stamp_future"] == "1"


def test_node_goes_stale_without_joint_states_and_recovers(start_node, test_session):
    node = start_node("estimator", timing="lockstep")
    test_session.subscribe("robot_state")
    test_session.subscribe("events")
    drive = simulate_drive(ROBOT.H, duration_s=1.0, seed=33, fix_latency_s=0.0)
    samples = joint_states(drive, ROBOT.arm_joint_names, ROBOT.wheel_joint_names)
    play(test_session, drive, samples)
    test_session.collect("robot_state", len(samples), timeout=20.0)
    last = samples[-1]
    # time goes on (clock), joint states do not: past the timeout the node is stale
    for k in range(1, 80):
        test_session.publish("clock", clock_msg(last.stamp_ns + k * 10_000_000))
    ev = test_session.wait_for_event("stale", timeout=10.0)
    assert "joint_states silent" in ev.msg.data
    status = estimator_status(test_session, lambda st: st.message.startswith("stale"))
    assert status.level == 2
    # the stream returns: the next fix and joint states bring the state back
    t = last.stamp_ns + 80 * 10_000_000
    z = last.pose_true
    test_session.publish("clock", clock_msg(t))
    test_session.publish("base_pose_fix", fix_msg(t, z))
    test_session.publish("joint_states", js_msg(t, last.names, last.position, np.r_[last.velocity[:7], np.zeros(4)]))
    test_session.wait_for_event("fresh", timeout=10.0)
    rx = test_session.wait_for("robot_state", timeout=10.0)
    assert codec.time_to_ns(rx.msg.header.stamp) == t
    np.testing.assert_allclose(rx.msg.base_pose[:2], z[:2], atol=0.05)
    assert node.alive()


def test_node_output_does_not_depend_on_how_the_samples_are_batched(start_node, test_session):
    """Lockstep reproducibility: which fixes a snapshot includes follows the publication order
    (attachment timestamps), not how many samples wait in the inboxes when the node looks."""
    drive = simulate_drive(ROBOT.H, duration_s=4.0, seed=34, fix_latency_s=0.05)
    samples = joint_states(drive, ROBOT.arm_joint_names, ROBOT.wheel_joint_names)
    inbox = test_session.subscribe("robot_state")
    runs = []
    for name, paced in (("est_burst", False), ("est_paced", True)):
        node = start_node("estimator", name=name, timing="lockstep")
        by_stamp = {s.stamp_ns: s for s in samples}
        payloads = []
        for kind, s in drive.events():
            if kind == "fix":
                test_session.publish("base_pose_fix", fix_msg(s.stamp_ns, s.z))
                continue
            j = by_stamp[s.stamp_ns]
            test_session.publish("clock", clock_msg(j.stamp_ns))
            test_session.publish("joint_states", js_msg(j.stamp_ns, j.names, j.position, j.velocity))
            if paced and s.stamp_ns >= drive.fixes[0].arrival_ns:      # wait for each answer: no batching
                payloads.append(inbox.recv(10.0).payload)
        if not paced:
            payloads = [rx.payload for rx in test_session.collect("robot_state", len(samples) - 5, timeout=30.0)]
        assert node.stop() == 0
        runs.append(payloads)
    assert len(runs[0]) == len(runs[1]) > 350
    assert runs[0] == runs[1]


def test_node_checks_the_plants_robot_description(start_node, test_session):
    start_node("estimator", timing="lockstep")
    test_session.publish("robot_description", codec.new("std_msgs/msg/String", data=ROBOT.urdf_text))
    ok = test_session.wait_for_diagnostics(lambda st: st.name == "estimator: model", timeout=10.0)
    assert ok.level == 0 and "matches" in ok.message
    other = cached_robot("pedestal").urdf_text
    test_session.publish("robot_description", codec.new("std_msgs/msg/String", data=other))
    bad = test_session.wait_for_diagnostics(lambda st: st.name == "estimator: model" and st.level == 2, timeout=10.0)
    assert "variant 'paper'" in bad.message
