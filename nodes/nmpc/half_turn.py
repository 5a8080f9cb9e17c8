"""A deliberate first guess for references a half turn away (scenarios 1, 4, 6 and 8).

Why: with E^theta = f(I) - f(R^T R_r) (eq. 14) and a scalar weight Q_theta, the orientation
cost of a rotation R is 2 Q_theta (3 - tr(R^T R_r)) = 4 Q_theta (1 - cos angle) (the Euler
prediction drifts off SO(3), which adds a little): a maximum when R_r is R turned by pi. Its gradient vanishes there, and
turning either way about the error axis is
a descent: the first optimum is not unique. From a zero first guess the solvers then pick a
direction from round-off and the weak coupling with the position error, differently per
backend and run, and the branch decides which joints run into their limits later: without
this seed scenario 4 (Ry(pi)) stalls 3 mm from its goal in a joint-limited local minimum
(measured), with it all four half-turn scenarios converge.

What: at a cold start whose error angle is within ``threshold_rad`` of pi, choose the sign s
of the rotation about the error axis a (world frame) for which the joints doing it have the
most headroom: with qdot_s = J_w^+ (s a) (damped least squares on the arm's angular Jacobian,
rotated into the world frame), the score is the smallest over the joints of (distance to the
limit the joint moves towards) / |qdot_s,i|, and the larger score wins. The first guess then
turns the arm that way at the joint speed limit over the horizon; the solver takes it from
there. The problem solved is unchanged: only where its solver starts.
"""
from __future__ import annotations

import numpy as np

from mmpc.model.pose import rot_z
from mmpc.model.robot import RobotModel

__all__ = ["half_turn_direction", "half_turn_controls"]


def half_turn_direction(R_world_ee: np.ndarray, R_ref: np.ndarray, q: np.ndarray, yaw_rad: float,
                        robot: RobotModel, threshold_rad: float, damping: float = 0.1
                        ) -> tuple[np.ndarray, float] | None:
    """(qdot direction (7,), score) rotating the ee towards R_ref the chosen way, or None if the
    error angle is below pi - threshold_rad (then the orientation gradient is informative)."""
    R_err = np.asarray(R_ref, float) @ np.asarray(R_world_ee, float).T   # world-frame rotation R -> R_ref
    angle = float(np.arccos(np.clip((np.trace(R_err) - 1.0) / 2.0, -1.0, 1.0)))
    if angle < np.pi - threshold_rad:
        return None
    # the axis: eigenvector of the symmetric part with the largest eigenvalue (exact at pi,
    # where the skew part that usually gives the axis vanishes)
    vals, vecs = np.linalg.eigh(0.5 * (R_err + R_err.T))
    axis = vecs[:, int(np.argmax(vals))]
    J_w = rot_z(yaw_rad) @ robot.jacobian_base(q)[3:6]                   # arm angular Jacobian, world axes
    pinv = J_w.T @ np.linalg.inv(J_w @ J_w.T + damping ** 2 * np.eye(3))
    q_lower, q_upper = np.asarray(robot.q_lower, float), np.asarray(robot.q_upper, float)
    best: tuple[np.ndarray, float] | None = None
    for sign in (1.0, -1.0):
        qdot = pinv @ (sign * axis)
        headroom = np.where(qdot > 0, q_upper - q, q - q_lower)
        moving = np.abs(qdot) > 1e-9 * np.max(np.abs(qdot))
        score = float(np.min(headroom[moving] / np.abs(qdot[moving])))
        if best is None or score > best[1]:
            best = (qdot, score)
    return best


def half_turn_controls(direction: np.ndarray, horizon: int, qdot_max_rad_s: np.ndarray) -> np.ndarray:
    """Controls (horizon, 10): the base still, the arm along ``direction`` at its speed limit."""
    scale = np.min(np.asarray(qdot_max_rad_s, float) / np.maximum(np.abs(direction), 1e-12))
    U = np.zeros((horizon, 10))
    U[:, 3:10] = direction * scale
    return U
