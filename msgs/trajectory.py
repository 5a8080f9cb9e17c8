"""Trajectories on the wire: :class:`mmpc.model.trajectory.Trajectory` <-> ``nav_msgs/Path``.

    traj, t0_ns = trajectory_from_path(msg, interpolation="cubic")   # what the planner takes from `trajectory`
    msg = path_msg(stamps_ns, P, R)                                  # trajectory/active: the one in force, sampled

A Path is the trajectory's waypoints in order, each a ``geometry_msgs/PoseStamped`` of
``ee_link`` in ``odom`` (``world`` and an empty frame are taken as odom; no tf lookup) whose
``header.stamp`` is the time of that waypoint on the graph's clock (simulation time in
lockstep). A first stamp of 0 means relative times: the trajectory then starts at the
planner's next control instant. Stamps must increase; at least 2 poses; unit quaternions
(norm within 1e-2, normalised). The waypoints are interpolated as the planner's
``tracking`` says (cubic in position, the SO(3) geodesic in orientation: mmpc.model.trajectory).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from mmpc.errors import ConfigError, MessageError
from mmpc.model.frames import INERTIAL_FRAMES, ODOM_FRAME
from mmpc.model.pose import rot_from_quat
from mmpc.model.trajectory import Interpolation, Trajectory
from mmpc.msgs import codec, convert

__all__ = ["ACCEPTED_FRAMES", "path_msg", "trajectory_from_path", "poses_from_path"]

ACCEPTED_FRAMES = INERTIAL_FRAMES
_QUAT_NORM_TOLERANCE = 1e-2

_PoseStamped = codec.msg_class("geometry_msgs/msg/PoseStamped")
_Path = codec.msg_class("nav_msgs/msg/Path")


def _header(stamp_ns: int) -> Any:
    return codec.header(int(stamp_ns), ODOM_FRAME)


def path_msg(stamps_ns, P_world_ee, R_world_ee, stamp_ns: int | None = None) -> Any:
    """A Path of the poses (P (n, 3), R (n, 3, 3)) at ``stamps_ns``, in odom (header: ``stamp_ns`` or the first)."""
    poses = []
    for t, p, R in zip(stamps_ns, np.asarray(P_world_ee, float), np.asarray(R_world_ee, float)):
        poses.append(_PoseStamped(header=_header(int(t)), pose=convert.pose(p, R)))
    first = int(stamps_ns[0]) if len(poses) else 0
    return _Path(header=_header(first if stamp_ns is None else stamp_ns), poses=poses)


def poses_from_path(msg: Any, topic: str = "trajectory") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps_ns (n,), P (n, 3), R (n, 3, 3)) of a Path; MessageError (one line) if malformed."""
    if str(msg.header.frame_id) not in ACCEPTED_FRAMES:
        raise MessageError(f"{topic}: frame_id '{msg.header.frame_id}' (expected odom: no tf lookup is done)")
    n = len(msg.poses)
    if n < 2:
        raise MessageError(f"{topic}: {n} pose(s) (expected at least 2 waypoints)")
    t = np.empty(n, np.int64)
    P, R = np.empty((n, 3)), np.empty((n, 3, 3))
    for i, ps in enumerate(msg.poses):
        if str(ps.header.frame_id) not in ACCEPTED_FRAMES:
            raise MessageError(f"{topic}: pose {i} in frame '{ps.header.frame_id}' (expected odom)")
        t[i] = codec.time_to_ns(ps.header.stamp)
        pos, o = ps.pose.position, ps.pose.orientation
        P[i] = (pos.x, pos.y, pos.z)
        quat = np.array([o.x, o.y, o.z, o.w], float)
        if not (np.all(np.isfinite(P[i])) and np.all(np.isfinite(quat))):
            raise MessageError(f"{topic}: pose {i} has a NaN or infinite value")
        if abs(float(np.linalg.norm(quat)) - 1.0) > _QUAT_NORM_TOLERANCE:
            raise MessageError(f"{topic}: pose {i}'s quaternion has norm {np.linalg.norm(quat):.4g} (expected 1)")
        R[i] = rot_from_quat(quat)
    return t, P, R


def trajectory_from_path(msg: Any, interpolation: Interpolation = "cubic", topic: str = "trajectory") -> tuple[Trajectory, int | None]:
    """(Trajectory, its t = 0 on the graph's clock, or None for relative stamps starting at 0)."""
    t, P, R = poses_from_path(msg, topic)
    try:
        traj = Trajectory((t - t[0]) * 1e-9, P, R, interpolation=interpolation, source=topic)
    except ConfigError as exc:
        raise MessageError(str(exc)) from None
    return traj, (None if t[0] == 0 else int(t[0]))
