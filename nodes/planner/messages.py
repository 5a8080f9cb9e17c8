"""The planner's side of the wire: messages to core inputs and core outputs to messages (pure, no session).

Inputs: ``robot_state`` (mmpc_msgs/RobotState) -> :class:`~mmpc.planner.core.StateSnapshot`;
``reference`` (geometry_msgs/PoseStamped) -> position, quaternion (x, y, z, w) and frame.
Outputs of one :class:`~mmpc.planner.core.PlannerStep`: ``cmd`` (mmpc_msgs/Command),
``solver_stats`` (mmpc_msgs/SolverStats, same header and state stamp) and ``predicted_path``
(nav_msgs/Path in ``odom``: pose k stamped state stamp + k tau).
"""
from __future__ import annotations

import math

import numpy as np

from mmpc.msgs import codec
from mmpc.msgs.convert import BASE_FRAME, ODOM_FRAME, pose, position_of, quat_of
from mmpc.nmpc.backends import Status
from mmpc.planner.core import PlannerStep
from mmpc.planner.feedback import StateSnapshot
from mmpc.planner.progress import HELD_STATUS

__all__ = ["ODOM_FRAME", "BASE_FRAME", "FALLBACK_CODES", "snapshot_from_msg", "reference_fields",
           "goal_msg", "command_msg", "solver_stats_msg", "path_msg"]

_PoseStamped = codec.msg_class("geometry_msgs/msg/PoseStamped")
_Path = codec.msg_class("nav_msgs/msg/Path")
_Command = codec.msg_class("mmpc_msgs/msg/Command")
_SolverStats = codec.msg_class("mmpc_msgs/msg/SolverStats")

#: ``SolverStats.cost`` when the solve gave no solution (NaN would be dropped by every receiver).
NO_COST = -1.0
#: The core's fallback names -> the wire's Command.FALLBACK_* values.
FALLBACK_CODES = {"none": _Command.FALLBACK_NONE, "shifted": _Command.FALLBACK_SHIFTED, "zero": _Command.FALLBACK_ZERO}


# --------------------------------------------------------------------------- inputs
def snapshot_from_msg(msg) -> StateSnapshot:
    """RobotState -> StateSnapshot (stamp = the joint-state stamp the snapshot comes from)."""
    return StateSnapshot(stamp_ns=codec.time_to_ns(msg.header.stamp),
                         base_pose=np.asarray(msg.base_pose, float).copy(), q=np.asarray(msg.q, float).copy(),
                         p_world_ee=np.asarray(msg.p_world_ee, float).copy(),
                         theta_world_ee=np.asarray(msg.theta_world_ee, float).copy())


def reference_fields(msg) -> dict:
    """PoseStamped -> keyword arguments of ``PlannerCore.set_reference``."""
    return {"p_world_ee": position_of(msg.pose), "quat_xyzw": quat_of(msg.pose), "frame_id": str(msg.header.frame_id)}


def goal_msg(goal, stamp_ns: int):
    """The goal in force (``goal/active``): a :class:`~mmpc.planner.core.Goal` as PoseStamped in odom."""
    return reference_msg(stamp_ns, goal.p_world_ee, goal.R_world_ee)


def reference_msg(stamp_ns: int, p_world_ee, R_world_ee, frame_id: str = ODOM_FRAME):
    """A goal as PoseStamped (what a user publishes on ``reference``)."""
    return _PoseStamped(header=codec.header(stamp_ns, frame_id), pose=pose(p_world_ee, R_world_ee))


# --------------------------------------------------------------------------- outputs
def command_msg(step: PlannerStep, stamp_ns: int):
    """The command answering ``step.state_stamp_ns`` (header in base_link, the frame of the twist)."""
    return _Command(header=codec.header(stamp_ns, BASE_FRAME), state_stamp=codec.ns_to_time(step.state_stamp_ns),
                    base_twist=np.asarray(step.u, float).copy(), joint_velocities=np.asarray(step.qdot, float).copy(),
                    fallback=FALLBACK_CODES[step.fallback])


def status_text(status: int, text: str) -> str:
    """``SolverStats.status_text``: the status's name first, then the backend's words, so that the
    two fields say the same thing (``solved: iteration budget (4 iterations)``: a usable solution,
    the real-time iteration stopped by its time budget; ``time_budget: ...``: no usable solution)."""
    if int(status) == HELD_STATUS:
        name = "held"
    else:
        try:
            name = Status(int(status)).name.lower()
        except ValueError:
            name = f"status {int(status)}"
    return f"{name}: {text}" if text and not text.startswith(name) else (text or name)


def solver_stats_msg(step: PlannerStep, stamp_ns: int):
    """SolverStats of the same solve, with the command's header stamp and state stamp."""
    return _SolverStats(header=codec.header(stamp_ns, ""), state_stamp=codec.ns_to_time(step.state_stamp_ns),
                        backend=step.backend, status=int(step.status), status_text=status_text(step.status, step.status_text),
                        iterations=int(step.iterations), solve_time_s=float(step.solve_time_s),
                        cost=float(step.cost) if math.isfinite(step.cost) else NO_COST, position_error_m=float(step.position_error_m),
                        orientation_error=float(step.orientation_error), fallback=FALLBACK_CODES[step.fallback],
                        deadline_misses=int(step.deadline_misses), converged=bool(step.converged))


def path_msg(step: PlannerStep, stamp_ns: int, tau_ns: int):
    """The predicted end-effector poses over the horizon, in odom (for viewers).

    Orientations: the NMPC's predicted ones (projected onto SO(3)) when it gives them, else
    the measured orientation for every pose.
    """
    P = np.asarray(step.predicted_p_world_ee, float).reshape(-1, 3)
    Rs = step.predicted_R_world_ee
    poses = []
    for k, p in enumerate(P):
        R = step.R_world_ee_measured if Rs is None or k >= len(Rs) else Rs[k]
        poses.append(_PoseStamped(header=codec.header(step.state_stamp_ns + k * tau_ns, ODOM_FRAME), pose=pose(p, R)))
    return _Path(header=codec.header(stamp_ns, ODOM_FRAME), poses=poses)
