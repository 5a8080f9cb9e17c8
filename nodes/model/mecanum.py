"""The mecanum wheel map of eq. (2): wheel speeds omega = H u from the base twist.

u = (u1, u2, u3) = (forward m/s, left m/s, yaw rate rad/s) in ``base_link`` (eq. 1).

Wheel order (the rows of H) is ``WHEEL_ORDER`` = front_left, front_right, rear_right,
rear_left. That is the order eq. (2)'s signs imply (it is Lynch & Park's, Modern Robotics
eq. 13.10, the paper's source): for a wheel at (x_i, y_i) in base_link with roller angle
gamma_i, omega_i = (1/r) [1, tan(gamma_i), x_i tan(gamma_i) - y_i] u; the rows
[1, -1, -(l+w)], [1, 1, l+w], [1, -1, l+w], [1, 1, -(l+w)] solve to
(l, w), (l, -w), (-l, -w), (-l, w) with gamma = -45, +45, -45, +45 degrees.
Positive omega_i turns the wheel about its +y axis (base_link's left), driving the base
forward.
"""
from __future__ import annotations

import numpy as np

from mmpc.errors import ModelError

__all__ = ["WHEEL_ORDER", "wheel_map", "wheel_positions", "wheel_speeds",
           "twist_from_wheels", "scale_to_wheel_limit"]

WHEEL_ORDER: tuple[str, str, str, str] = ("front_left", "front_right", "rear_right", "rear_left")


def wheel_positions(l_m: float, w_m: float) -> dict[str, tuple[float, float]]:
    """(x, y) of each wheel centre in base_link, in ``WHEEL_ORDER``: l half wheelbase, w half track."""
    signs = {"front_left": (1, 1), "front_right": (1, -1), "rear_right": (-1, -1), "rear_left": (-1, 1)}
    return {name: (sx * l_m, sy * w_m) for name, (sx, sy) in signs.items()}


def wheel_map(r_m: float, l_m: float, w_m: float) -> np.ndarray:
    """H (4x3) of eq. (2), rows in ``WHEEL_ORDER``: omega_rad_s = H @ u."""
    if r_m <= 0.0 or l_m < 0.0 or w_m < 0.0:
        raise ModelError(f"wheel_map: expected r > 0, l >= 0, w >= 0, got r={r_m}, l={l_m}, w={w_m}")
    k = l_m + w_m
    return np.array([
        [1.0, -1.0, -k],  # front_left
        [1.0, 1.0, k],    # front_right
        [1.0, -1.0, k],   # rear_right
        [1.0, 1.0, -k],   # rear_left
    ]) / r_m


def wheel_speeds(H: np.ndarray, u: np.ndarray) -> np.ndarray:
    """omega (rad/s, WHEEL_ORDER) = H u, eq. (2)."""
    return np.asarray(H, dtype=float) @ np.asarray(u, dtype=float).reshape(3)


def twist_from_wheels(H: np.ndarray, omega_rad_s: np.ndarray) -> np.ndarray:
    """Base twist u from four wheel speeds, least squares (pseudo-inverse of H).

    Exact when the wheel speeds are consistent (omega in the range of H); otherwise the
    twist whose wheel speeds are nearest in the 2-norm (the slip is averaged out).
    """
    return np.linalg.pinv(np.asarray(H, dtype=float)) @ np.asarray(omega_rad_s, dtype=float).reshape(4)


def scale_to_wheel_limit(H: np.ndarray, u: np.ndarray, omega_max_rad_s: float) -> np.ndarray:
    """Scale the whole twist (direction kept) so that ||H u||_inf <= omega_max (the set U_mr after eq. 2)."""
    u = np.asarray(u, dtype=float).reshape(3)
    peak = float(np.max(np.abs(np.asarray(H, dtype=float) @ u)))
    if peak <= omega_max_rad_s or peak == 0.0:
        return u.copy()
    return u * (omega_max_rad_s / peak)
