"""The estimator's messages: round trips through CDR, and a /tf tree that composes to the FK."""
from __future__ import annotations

import numpy as np
import pytest

from mmpc.estimator import messages as M
from mmpc.estimator.core import Estimator
from mmpc.estimator.synthetic import joint_states, simulate_drive
from mmpc.model.pose import quat_from_rot, rot_from_quat, rot_z
from mmpc.model.robot import cached_robot
from mmpc.msgs import codec

ROBOT = cached_robot("paper")


@pytest.fixture(scope="module")
def snap():
    drive = simulate_drive(ROBOT.H, duration_s=3.0, seed=21)
    samples = {s.stamp_ns: s for s in joint_states(drive, ROBOT.arm_joint_names, ROBOT.wheel_joint_names)}
    est = Estimator(ROBOT)
    for kind, s in drive.events():
        if kind == "fix":
            est.on_fix(s.stamp_ns, [s.z[0], s.z[1], 0.0], quat_from_rot(rot_z(s.z[2])), frame_id="odom")
        else:
            j = samples[s.stamp_ns]
            est.on_joint_state(j.stamp_ns, j.names, j.position, j.velocity)
    return est.snapshot()


def roundtrip(msg):
    return codec.decode(codec.encode(msg), msg.__msgtype__)


def test_robot_state_carries_the_snapshot(snap):
    m = roundtrip(M.robot_state(snap))
    assert codec.time_to_ns(m.header.stamp) == snap.stamp_ns and m.header.frame_id == "odom"
    np.testing.assert_array_equal(m.base_pose, snap.base_pose)
    np.testing.assert_array_equal(m.base_covariance.reshape(3, 3), snap.base_covariance)
    np.testing.assert_array_equal(m.q, snap.q)
    np.testing.assert_array_equal(m.qdot, snap.qdot)
    np.testing.assert_array_equal(m.p_world_ee, snap.p_world_ee)
    np.testing.assert_array_equal(m.theta_world_ee.reshape(3, 3, order="F"), snap.R_world_ee)   # columns stacked


def test_odometry_and_ee_pose(snap):
    odom = roundtrip(M.odometry(snap, ROBOT.base_height_m))
    assert odom.header.frame_id == "odom" and odom.child_frame_id == "base_link"
    p, o = odom.pose.pose.position, odom.pose.pose.orientation
    np.testing.assert_allclose([p.x, p.y, p.z], [snap.base_pose[0], snap.base_pose[1], ROBOT.base_height_m])
    np.testing.assert_allclose(rot_from_quat([o.x, o.y, o.z, o.w]), rot_z(snap.base_pose[2]), atol=1e-12)
    C = odom.pose.covariance.reshape(6, 6)
    np.testing.assert_array_equal(C[np.ix_([0, 1, 5], [0, 1, 5])], snap.base_covariance)
    assert np.count_nonzero(C) == np.count_nonzero(snap.base_covariance)
    assert odom.twist.twist.linear.x == snap.base_twist[0] and odom.twist.twist.angular.z == snap.base_twist[2]
    ee = roundtrip(M.ee_pose(snap))
    q = ee.pose.orientation
    np.testing.assert_allclose([ee.pose.position.x, ee.pose.position.y, ee.pose.position.z], snap.p_world_ee)
    np.testing.assert_allclose(rot_from_quat([q.x, q.y, q.z, q.w]), snap.R_world_ee, atol=1e-12)


def test_tf_tree_composes_to_the_forward_kinematics(snap):
    tree = M.JointTree(ROBOT)
    transforms = roundtrip(M.tf_dynamic(snap, tree)).transforms + roundtrip(M.tf_static(tree)).transforms
    parent = {}
    for t in transforms:
        assert t.child_frame_id not in parent, "a frame with two parents"
        tr, r = t.transform.translation, t.transform.rotation
        parent[t.child_frame_id] = (t.header.frame_id, np.array([tr.x, tr.y, tr.z]), rot_from_quat([r.x, r.y, r.z, r.w]))
    # every URDF link hangs off world
    links = {j.child for j in tree.joints} | {"base_link"}
    for link in links:
        frame, hops = link, 0
        while frame != "world":
            frame, hops = parent[frame][0], hops + 1
            assert hops < 20
    # compose world -> ... -> ee_link
    p, R, frame = np.zeros(3), np.eye(3), "ee_link"
    while frame != "world":
        up, p_up, R_up = parent[frame]
        p, R = p_up + R_up @ p, R_up @ R
        frame = up
    np.testing.assert_allclose(p, snap.p_world_ee, atol=1e-12)
    np.testing.assert_allclose(R, snap.R_world_ee, atol=1e-12)
    stamps = {codec.time_to_ns(t.header.stamp) for t in roundtrip(M.tf_dynamic(snap, tree)).transforms}
    assert stamps == {snap.stamp_ns}


def test_fix_and_joint_state_fields_read_the_messages():
    cov = np.arange(36.0)
    msg = codec.new("geometry_msgs/msg/PoseWithCovarianceStamped", header=codec.header(123, "odom"),
                    pose=codec.new("geometry_msgs/msg/PoseWithCovariance",
                                   pose=codec.new("geometry_msgs/msg/Pose",
                                                  position=codec.new("geometry_msgs/msg/Point", x=1.0, y=2.0),
                                                  orientation=codec.new("geometry_msgs/msg/Quaternion", w=1.0)),
                                   covariance=cov))
    f = M.fix_fields(roundtrip(msg))
    assert f["stamp_ns"] == 123 and f["frame_id"] == "odom" and tuple(f["position_xyz"]) == (1.0, 2.0, 0.0)
    assert tuple(f["quat_xyzw"]) == (0.0, 0.0, 0.0, 1.0)
    np.testing.assert_array_equal(f["covariance_6x6"], cov)
    js = codec.new("sensor_msgs/msg/JointState", header=codec.header(5_000_000_001, ""), name=["a", "b"],
                   position=[1.0, 2.0], velocity=[3.0, 4.0])
    stamp, names, pos, vel = M.joint_state_fields(roundtrip(js))
    assert stamp == 5_000_000_001 and names == ("a", "b")
    np.testing.assert_array_equal(pos, [1.0, 2.0])
    np.testing.assert_array_equal(vel, [3.0, 4.0])
