"""The plant's samples as ROS 2 messages and back (pure: codec only, no session).

Stamps: the core counts simulation time from 0; on the wire a stamp is
``epoch_ns + t_sim_ns`` with ``epoch_ns = 0`` in lockstep (pure simulation time) and the
wall clock at the start in realtime (wall-anchored simulation time).
"""
from __future__ import annotations

import math

import numpy as np

from mmpc.msgs import codec
from mmpc.msgs.convert import ODOM_FRAME, pose_quat
from mmpc.plant.command import Command
from mmpc.plant.sensors import BaseFixSample, JointStateSample, PoseSample

__all__ = ["ODOM_FRAME", "clock_msg", "joint_state_msg", "pose_msg", "fix_msg", "command_from_msg"]



def clock_msg(t_ns: int, epoch_ns: int = 0):
    return codec.new("rosgraph_msgs/msg/Clock", clock=codec.ns_to_time(epoch_ns + t_ns))


def joint_state_msg(s: JointStateSample, epoch_ns: int = 0):
    return codec.new("sensor_msgs/msg/JointState", header=codec.header(epoch_ns + s.stamp_ns),
                     name=list(s.names), position=s.position, velocity=s.velocity, effort=s.effort)


def pose_msg(s: PoseSample, epoch_ns: int = 0):
    """Ground truth: geometry_msgs/PoseStamped in ``odom``."""
    return codec.new("geometry_msgs/msg/PoseStamped", header=codec.header(epoch_ns + s.stamp_ns, ODOM_FRAME),
                     pose=pose_quat(s.p_world_m, s.quat_xyzw))


def fix_msg(s: BaseFixSample, epoch_ns: int = 0):
    """The localization fix: geometry_msgs/PoseWithCovarianceStamped of base_link in ``odom``."""
    half = 0.5 * s.yaw_rad
    quat = (0.0, 0.0, math.sin(half), math.cos(half))
    PoseWithCovariance = codec.msg_class("geometry_msgs/msg/PoseWithCovariance")
    return codec.new("geometry_msgs/msg/PoseWithCovarianceStamped",
                     header=codec.header(epoch_ns + s.stamp_ns, ODOM_FRAME),
                     pose=PoseWithCovariance(pose=pose_quat((s.x_m, s.y_m, s.z_m), quat),
                                             covariance=np.asarray(s.covariance, float).reshape(36)))


def command_from_msg(msg, epoch_ns: int = 0) -> Command:
    """mmpc_msgs/Command -> the core's Command, stamps in simulation ns."""
    return Command(stamp_ns=codec.time_to_ns(msg.header.stamp) - epoch_ns,
                   state_stamp_ns=codec.time_to_ns(msg.state_stamp) - epoch_ns,
                   base_twist=tuple(float(v) for v in msg.base_twist),
                   joint_velocities=tuple(float(v) for v in msg.joint_velocities),
                   fallback=int(msg.fallback) != 0)
