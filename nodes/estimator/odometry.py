"""Wheel odometry: the base twist from the four wheel speeds, with its covariance.

u = H^+ omega (least squares through eq. 2: ``mmpc.model.mecanum.twist_from_wheels``, with
H^+ computed once);
Sigma_u = H^+ Sigma_omega H^+T with Sigma_omega = diag((rel |omega_i|)^2 + abs^2) from
``SensorNoise`` (the measured speed stands in for the true one in the relative term).
"""
from __future__ import annotations

import numpy as np

from mmpc.estimator.params import SensorNoise

__all__ = ["WheelOdometry"]


class WheelOdometry:
    """Twist and twist covariance from wheel speeds, for one wheel map H (rows in WHEEL_ORDER)."""

    def __init__(self, H: np.ndarray, noise: SensorNoise) -> None:
        self.H = np.asarray(H, dtype=float)
        self.H_pinv = np.linalg.pinv(self.H)
        self.noise = noise

    def twist(self, omega_rad_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u, Sigma_u): forward m/s, left m/s, yaw rate rad/s in base_link, and its 3x3 covariance."""
        omega = np.asarray(omega_rad_s, dtype=float).reshape(4)
        u = self.H_pinv @ omega
        var = (self.noise.wheel_speed_rel_std * omega) ** 2 + self.noise.wheel_speed_abs_std_rad_s ** 2
        Sigma_u = (self.H_pinv * var) @ self.H_pinv.T
        return u, Sigma_u
