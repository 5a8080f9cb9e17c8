"""Poses and frames on the wire: the one home of the conversions every node's messages share.

Time and headers are :func:`mmpc.msgs.codec.ns_to_time` / :func:`mmpc.msgs.codec.header`;
here the geometry: ``geometry_msgs/Pose`` from (p, R) or (p, quaternion x y z w) and back,
and the frame names (:mod:`mmpc.model.frames`, re-exported: ``odom`` for every pose on the
wire, ``world`` its identity parent, ``base_link``, ``ee_link``). Pure (no session).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from mmpc.model.frames import BASE_FRAME, EE_FRAME, INERTIAL_FRAMES, ODOM_FRAME, WORLD_FRAME
from mmpc.model.pose import quat_from_rot, rot_from_quat
from mmpc.msgs import codec

__all__ = ["WORLD_FRAME", "ODOM_FRAME", "BASE_FRAME", "EE_FRAME", "INERTIAL_FRAMES", "point", "vector3",
           "quaternion", "pose", "pose_quat", "pose_from_msg", "position_of", "quat_of"]

# The rosbags classes, looked up once (these are on the nodes' hot paths).
_Point = codec.msg_class("geometry_msgs/msg/Point")
_Vector3 = codec.msg_class("geometry_msgs/msg/Vector3")
_Quaternion = codec.msg_class("geometry_msgs/msg/Quaternion")
_Pose = codec.msg_class("geometry_msgs/msg/Pose")


def point(p) -> Any:
    """geometry_msgs/Point of a 3-vector, m."""
    return _Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def vector3(v) -> Any:
    """geometry_msgs/Vector3 of a 3-vector."""
    return _Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def quaternion(R) -> Any:
    """geometry_msgs/Quaternion of a rotation matrix (x, y, z, w)."""
    x, y, z, w = (float(v) for v in quat_from_rot(R))
    return _Quaternion(x=x, y=y, z=z, w=w)


def pose(p, R) -> Any:
    """geometry_msgs/Pose of a position (m) and a rotation matrix."""
    return _Pose(position=point(p), orientation=quaternion(R))


def pose_quat(p, quat_xyzw) -> Any:
    """geometry_msgs/Pose of a position (m) and a quaternion (x, y, z, w), taken as given."""
    x, y, z, w = (float(v) for v in quat_xyzw)
    return _Pose(position=point(p), orientation=_Quaternion(x=x, y=y, z=z, w=w))


def position_of(msg_pose) -> np.ndarray:
    """(3,) m of a geometry_msgs/Pose."""
    p = msg_pose.position
    return np.array([p.x, p.y, p.z], float)


def quat_of(msg_pose) -> np.ndarray:
    """(4,) quaternion (x, y, z, w) of a geometry_msgs/Pose, as received (not normalised)."""
    o = msg_pose.orientation
    return np.array([o.x, o.y, o.z, o.w], float)


def pose_from_msg(msg_pose) -> tuple[np.ndarray, np.ndarray]:
    """(p, R) of a geometry_msgs/Pose (the quaternion normalised by ``rot_from_quat``)."""
    return position_of(msg_pose), rot_from_quat(quat_of(msg_pose))
