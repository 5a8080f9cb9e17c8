"""Snapshots to ROS 2 messages and back: the estimator's side of the wire, pure (no session).

Frames: ``odom`` is the inertial frame (= ``world``, CONTRIBUTING.md); ``base_link`` sits
``base_height_m`` above it. /tf follows robot_state_publisher: one transform per URDF joint,
parent link -> child link, movable joints on ``tf`` at every snapshot, fixed joints on
``tf_static`` once, plus ``odom -> base_link`` from the estimate and a static identity
``world -> odom`` so that a viewer can use either name as its fixed frame.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from mmpc.estimator.core import EstimatorSnapshot
from mmpc.model.robot import RobotModel, urdf_attr
from mmpc.msgs import codec
from mmpc.msgs.convert import BASE_FRAME, EE_FRAME, ODOM_FRAME, WORLD_FRAME, pose, quaternion, vector3

__all__ = ["ODOM_FRAME", "WORLD_FRAME", "BASE_FRAME", "EE_FRAME", "JointTree", "odometry", "ee_pose",
           "robot_state", "tf_dynamic", "tf_static", "joint_state_fields", "fix_fields", "cov6_from_cov3"]

_COV_INDEX = (0, 1, 5)  # x, y, yaw rows/cols of a ROS 6x6 covariance (x, y, z, rot x, rot y, rot z)


def cov6_from_cov3(P: np.ndarray) -> np.ndarray:
    """36 numbers (ROS row-major 6x6) with the (x, y, yaw) covariance in place; z, roll, pitch
    are exactly known for a planar base (zero)."""
    C = np.zeros((6, 6))
    C[np.ix_(_COV_INDEX, _COV_INDEX)] = P
    return C.reshape(36)


# The rosbags classes, built directly on the hot path (codec.new walks the type definition
# on every call: ~40 us a message against ~2 us; a /tf message has 12 transforms).
_PoseStamped = codec.msg_class("geometry_msgs/msg/PoseStamped")
_PoseWithCovariance = codec.msg_class("geometry_msgs/msg/PoseWithCovariance")
_Twist = codec.msg_class("geometry_msgs/msg/Twist")
_TwistWithCovariance = codec.msg_class("geometry_msgs/msg/TwistWithCovariance")
_Odometry = codec.msg_class("nav_msgs/msg/Odometry")
_Transform = codec.msg_class("geometry_msgs/msg/Transform")
_TransformStamped = codec.msg_class("geometry_msgs/msg/TransformStamped")
_TFMessage = codec.msg_class("tf2_msgs/msg/TFMessage")
_RobotState = codec.msg_class("mmpc_msgs/msg/RobotState")


def _transform(header, child: str, p: np.ndarray, R: np.ndarray):
    return _TransformStamped(header=header, child_frame_id=child,
                             transform=_Transform(translation=vector3(p), rotation=quaternion(R)))


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def odometry(snap: EstimatorSnapshot, base_height_m: float):
    """nav_msgs/Odometry: pose of base_link in odom, twist in base_link (ROS convention), with covariances."""
    x, y, yaw = snap.base_pose
    u = snap.base_twist
    return _Odometry(
        header=codec.header(snap.stamp_ns, ODOM_FRAME), child_frame_id=BASE_FRAME,
        pose=_PoseWithCovariance(pose=pose(np.array([x, y, base_height_m]), _rot_z(yaw)),
                                 covariance=cov6_from_cov3(snap.base_covariance)),
        twist=_TwistWithCovariance(twist=_Twist(linear=vector3((u[0], u[1], 0.0)), angular=vector3((0.0, 0.0, u[2]))),
                                   covariance=cov6_from_cov3(snap.base_twist_covariance)))


def ee_pose(snap: EstimatorSnapshot):
    """geometry_msgs/PoseStamped: ee_link in odom."""
    return _PoseStamped(header=codec.header(snap.stamp_ns, ODOM_FRAME), pose=pose(snap.p_world_ee, snap.R_world_ee))


def robot_state(snap: EstimatorSnapshot):
    """mmpc_msgs/RobotState: the planner's snapshot (header.stamp = the joint state's stamp)."""
    f = np.ascontiguousarray
    return _RobotState(header=codec.header(snap.stamp_ns, ODOM_FRAME), base_pose=f(snap.base_pose, dtype=np.float64),
                       base_covariance=f(snap.base_covariance.reshape(9), dtype=np.float64),
                       q=f(snap.q, dtype=np.float64), qdot=f(snap.qdot, dtype=np.float64),
                       p_world_ee=f(snap.p_world_ee, dtype=np.float64),
                       theta_world_ee=f(snap.theta_world_ee, dtype=np.float64))


@dataclass(frozen=True)
class _Joint:
    name: str
    type: str
    parent: str
    child: str


class JointTree:
    """The URDF's joints (parent link -> child link), for /tf."""

    def __init__(self, model: RobotModel) -> None:
        self.model = model
        root = ET.fromstring(model.urdf_text)
        where = f"{model.urdf_path}: joint"
        self.joints = tuple(_Joint(urdf_attr(j, "name", where), urdf_attr(j, "type", where),
                                   urdf_attr(j.find("parent"), "link", f"{where} <parent>"),
                                   urdf_attr(j.find("child"), "link", f"{where} <child>"))
                            for j in root.findall("joint"))
        self.movable = tuple(j for j in self.joints if j.type != "fixed")
        self.fixed = tuple(j for j in self.joints if j.type == "fixed")

    def relative(self, poses: dict, parent: str, child: str) -> tuple[np.ndarray, np.ndarray]:
        p_bp, R_bp = poses[parent]
        p_bc, R_bc = poses[child]
        return R_bp.T @ (p_bc - p_bp), R_bp.T @ R_bc


def tf_dynamic(snap: EstimatorSnapshot, tree: JointTree):
    """tf2_msgs/TFMessage: odom -> base_link, and parent -> child of every movable joint."""
    model = tree.model
    x, y, yaw = snap.base_pose
    transforms = [_transform(codec.header(snap.stamp_ns, ODOM_FRAME), BASE_FRAME,
                             np.array([x, y, model.base_height_m]), _rot_z(yaw))]
    poses = model.link_poses_base(snap.q, snap.wheel_angle_rad)
    for j in tree.movable:
        p, R = tree.relative(poses, j.parent, j.child)
        transforms.append(_transform(codec.header(snap.stamp_ns, j.parent), j.child, p, R))
    return _TFMessage(transforms=transforms)


def tf_static(tree: JointTree, stamp_ns: int = 0):
    """tf2_msgs/TFMessage: world -> odom (identity) and parent -> child of every fixed joint."""
    poses = tree.model.link_poses_base(np.zeros(7))
    transforms = [_transform(codec.header(stamp_ns, WORLD_FRAME), ODOM_FRAME, np.zeros(3), np.eye(3))]
    for j in tree.fixed:
        p, R = tree.relative(poses, j.parent, j.child)
        transforms.append(_transform(codec.header(stamp_ns, j.parent), j.child, p, R))
    return _TFMessage(transforms=transforms)


def joint_state_fields(msg) -> tuple[int, tuple[str, ...], np.ndarray, np.ndarray]:
    """(stamp_ns, names, position, velocity) of a sensor_msgs/JointState."""
    return codec.time_to_ns(msg.header.stamp), tuple(msg.name), msg.position, msg.velocity


def fix_fields(msg) -> dict:
    """Keyword arguments of ``Estimator.on_fix`` from a geometry_msgs/PoseWithCovarianceStamped."""
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    return dict(stamp_ns=codec.time_to_ns(msg.header.stamp), position_xyz=(p.x, p.y, p.z),
                quat_xyzw=(o.x, o.y, o.z, o.w), covariance_6x6=msg.pose.covariance, frame_id=msg.header.frame_id)
