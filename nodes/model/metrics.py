"""The paper's metrics and the kinematic facts every part shares (one definition each).

- The convergence thresholds of Section 4: |p - p_r| below 1 mm and E^theta below 1e-5.
- The errors: e_p = |p_world_ee - p_r| and E^theta = 3 - tr(R R_r^T), eq. (16).
- "Inside both thresholds" with one comparison (strictly below) and the settling time:
  the start of the final run of samples inside both.
- The command set U: wheel speeds |H u| <= omega_max (eq. 2) and |qdot| <= qdot_max.
- The exact base integration of eq. (1) for a body twist held constant.

numpy only (the report imports this without the NMPC).
"""
from __future__ import annotations

import math

import numpy as np

from mmpc.model.pose import orientation_error_metric

__all__ = ["POSITION_THRESHOLD_M", "ORIENTATION_THRESHOLD", "position_error_m", "orientation_error",
           "within_thresholds", "settling_index", "settling_time_s", "u_violation", "integrate_base_pose"]

#: Section 4: the goal is reached when |p - p_r| < 1 mm ...
POSITION_THRESHOLD_M = 1e-3
#: ... and E^theta = 3 - tr(R R_r^T) < 1e-5 (eq. 16; dimensionless, about 0.18 degrees).
ORIENTATION_THRESHOLD = 1e-5


def position_error_m(p_world_ee, p_ref) -> float:
    """e_p = |p_world_ee - p_r|, m."""
    d = np.asarray(p_world_ee, float) - np.asarray(p_ref, float)
    return float(math.sqrt(float(d @ d)))


def orientation_error(R_world_ee, R_ref) -> float:
    """E^theta = 3 - tr(R R_r^T), eq. (16)."""
    return orientation_error_metric(R_world_ee, R_ref)


def within_thresholds(e_p, e_theta, position_threshold_m: float = POSITION_THRESHOLD_M,
                      orientation_threshold: float = ORIENTATION_THRESHOLD):
    """Both errors strictly below their thresholds (NaN is outside); scalars or arrays alike."""
    if isinstance(e_p, float) and isinstance(e_theta, float):  # the per-period case, without numpy
        return e_p < position_threshold_m and e_theta < orientation_threshold
    e_p, e_theta = np.asarray(e_p, float), np.asarray(e_theta, float)
    inside = (e_p < position_threshold_m) & (e_theta < orientation_threshold)
    return bool(inside) if inside.ndim == 0 else inside


def settling_index(inside) -> int | None:
    """Index of the first sample of the final run inside the thresholds; None if the last is outside."""
    inside = np.asarray(inside, bool)
    if not inside.size or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return int(outside[-1]) + 1 if outside.size else 0


def settling_time_s(t_s, inside) -> float | None:
    """The time after which every sample stays inside (the first of the final run); None if the last is out."""
    i = settling_index(inside)
    return None if i is None else float(np.asarray(t_s, float)[i])


def u_violation(H, omega_max_rad_s: float, qdot_max_rad_s, u, qdot) -> float:
    """How far (u, qdot) is outside U, relative: max(|H u|_inf / omega_max, |qdot_i| / qdot_max_i) - 1.

    <= 0 inside U (eq. 2 for the wheels); inf for a non-finite command."""
    u, qdot = np.asarray(u, float), np.asarray(qdot, float)
    if not (np.isfinite(u).all() and np.isfinite(qdot).all()):
        return math.inf
    wheel = float(np.max(np.abs(np.asarray(H, float) @ u))) / float(omega_max_rad_s)
    joint = float(np.max(np.abs(qdot) / np.asarray(qdot_max_rad_s, float)))
    return max(wheel, joint) - 1.0


def integrate_base_pose(base_pose, u, tau_s: float) -> np.ndarray:
    """Base pose (x, y, yaw) after holding the body twist u = (forward, left, yaw rate) for tau_s, exactly.

    p(tau) = p + int_0^tau Rz(yaw + w t) [u1, u2] dt (eq. 1 integrated, not Euler-stepped).
    """
    x, y, yaw = (float(v) for v in base_pose)
    v1, v2, w = (float(v) for v in u)
    if abs(w) < 1e-12:
        c, s = np.cos(yaw) * tau_s, np.sin(yaw) * tau_s
    else:
        yaw1 = yaw + w * tau_s
        c, s = (np.sin(yaw1) - np.sin(yaw)) / w, -(np.cos(yaw1) - np.cos(yaw)) / w
    return np.array([x + c * v1 - s * v2, y + s * v1 + c * v2, yaw + w * tau_s])
