"""The feedback of Section 3: an estimator snapshot -> the measured state the NMPC starts from.

:func:`measured_state` is the one check and the one projection of a snapshot in the planner
process: finite numbers of the right sizes, and the orientation as the paper's 9-vector
theta = f(R_world_ee) (eq. 4, the columns of R stacked) made a rotation matrix, projected onto
SO(3) (an estimator's R is a rotation up to rounding; one far from it is refused). From there
on the planner and the NMPC use that R: it is a ``CheckedState``, which ``Nmpc`` does not check again.

:class:`LatencyCompensation` (realtime): the plant applies a command only when it arrives (the
solve plus the transport after the state's stamp) and runs the previous one until then, so
the state the new command starts from is the measured one with the last command held for that
time (exact joint and base integration, the end-effector pose moved by the forward
kinematics' increment). The latency is the median of the last few measured state-to-release
times plus ``latency_extra_s``.
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from mmpc.model.metrics import integrate_base_pose
from mmpc.model.pose import vec9
from mmpc.model.robot import RobotModel
from mmpc.nmpc.controller import CheckedState, MeasuredState

__all__ = ["StateSnapshot", "measured_state", "LatencyCompensation", "LATENCY_WINDOW"]

#: The latency compensation uses the median of this many last state-to-release times.
LATENCY_WINDOW = 15


@dataclass(frozen=True)
class StateSnapshot:
    """The estimator's snapshot (``robot_state``) in plain numbers, as received (not checked)."""

    stamp_ns: int                # stamp of the joint state it comes from
    base_pose: np.ndarray        # (x_m, y_m, yaw_rad) of base_link in odom
    q: np.ndarray                # (7,) rad
    p_world_ee: np.ndarray       # (3,) m
    theta_world_ee: np.ndarray   # (9,) f(R_world_ee), the columns of R stacked, eq. (4)

    @classmethod
    def from_pose(cls, stamp_ns: int, base_pose, q, p_world_ee, R_world_ee) -> "StateSnapshot":
        return cls(int(stamp_ns), np.asarray(base_pose, float), np.asarray(q, float),
                   np.asarray(p_world_ee, float), vec9(np.asarray(R_world_ee, float)))


def measured_state(state: StateSnapshot, rotation_tolerance: float) -> CheckedState | str:
    """The snapshot as the NMPC's measured state (R on SO(3)), or why it cannot be one.

    On the command's path, so kept lean: the estimator's R is a rotation up to rounding, and
    then (||M^T M - I||_F below 1e-12, det > 0) M is its own projection to that rounding;
    otherwise one SVD M = U S V^T gives both the check and the projection U V^T."""
    theta = np.asarray(state.theta_world_ee, float).ravel()
    base_pose, q = np.asarray(state.base_pose, float), np.asarray(state.q, float)
    p = np.asarray(state.p_world_ee, float)
    if (theta.shape != (9,) or base_pose.shape != (3,) or q.shape != (7,) or p.shape != (3,)
            or not (np.isfinite(theta).all() and np.isfinite(p).all() and np.isfinite(q).all()
                    and np.isfinite(base_pose).all())):
        return "state has a non-finite value or a wrong size"
    M = theta.reshape(3, 3, order="F")  # eq. (4): the columns of R stacked
    D = M.T @ M
    D[0, 0] -= 1.0
    D[1, 1] -= 1.0
    D[2, 2] -= 1.0
    dev = math.sqrt(float((D * D).sum()))  # ||M^T M - I||_F
    (a, b, c), (d, e, f), (g, h, i) = M.tolist()
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if dev <= 1e-12 and det > 0.0:
        R = M.copy()
    else:
        U, S, Vt = np.linalg.svd(M)
        dev = float(np.sqrt(np.sum((S * S - 1.0) ** 2)))  # ||M^T M - I||_F = ||S^2 - I||_F
        R = U @ Vt  # = project_so3(M) when det(M) > 0
        if not dev <= rotation_tolerance or S[2] <= 0.0 or np.linalg.det(R) <= 0.0:
            return f"state orientation is not a rotation (||R^T R - I|| = {dev:.3g})"
    return CheckedState(base_pose=base_pose, q=q, p_world_ee=p, R_world_ee=R)


class LatencyCompensation:
    """The measured state moved forward by the expected latency, the last command held (realtime)."""

    def __init__(self, robot: RobotModel, tau_s: float, latency_extra_s: float, *, enabled: bool) -> None:
        self.robot = robot
        self.tau_s = tau_s
        self.tau_ns = int(round(tau_s * 1e9))
        self.latency_extra_s = latency_extra_s
        self.enabled = enabled
        self._latencies_ns: collections.deque[int] = collections.deque(maxlen=LATENCY_WINDOW)
        self._released: tuple[int, np.ndarray, np.ndarray] | None = None  # (state stamp, u, qdot) last sent

    def released(self, state_stamp_ns: int, u: np.ndarray, qdot: np.ndarray, now_ns: int | None) -> None:
        """A command left for the state stamped ``state_stamp_ns`` (at ``now_ns``, if known)."""
        self._released = (state_stamp_ns, np.asarray(u, float), np.asarray(qdot, float))
        if now_ns is not None:
            self._latencies_ns.append(max(0, now_ns - state_stamp_ns))

    def expected_latency_s(self) -> float:
        """Expected time from a state's stamp to its command taking over at the plant: the median
        of the last measured state-to-release times plus ``latency_extra_s`` (0 before any)."""
        if not self._latencies_ns:
            return 0.0
        return min(float(np.median(self._latencies_ns)) * 1e-9 + self.latency_extra_s, self.tau_s)

    def compensated(self, measured: MeasuredState, stamp_ns: int) -> tuple[MeasuredState, float]:
        """The state when the command now solved takes over: ``measured`` with the command the
        plant runs now (the last one sent, if it answered the previous instant; else the plant
        is at rest or stopping: none) held for :meth:`expected_latency_s`. (state, seconds ahead)."""
        if not self.enabled or self._released is None:
            return measured, 0.0
        sent_ns, u, qdot = self._released
        dt = self.expected_latency_s()
        if dt <= 0.0 or not 0 < stamp_ns - sent_ns <= self.tau_ns + self.tau_ns // 2:
            return measured, 0.0
        base0, q0 = measured.base_pose, measured.q
        base1 = integrate_base_pose(base0, u, dt)
        q1 = q0 + dt * qdot
        p0, R0 = self.robot.fk_world_ee(base0, q0)
        p1, R1 = self.robot.fk_world_ee(base1, q1)
        R = (R1 @ R0.T) @ measured.R_world_ee
        # finite and on SO(3) when the measured state and the last command are (both checked once)
        moved = type(measured)(base_pose=base1, q=q1, p_world_ee=measured.p_world_ee + (p1 - p0), R_world_ee=R)
        return moved, dt
