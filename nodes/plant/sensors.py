"""Simulated sensors: sample schedules on the integer-ns sim clock, noise, fix latency.

Pure numpy; the physics core samples the true state and these turn it into measurements.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["Schedule", "JointStateSample", "BaseFixSample", "PoseSample", "DelayLine"]


@dataclass
class Schedule:
    """Fires at the first physics step at or after each multiple of ``period_ns``."""

    period_ns: int
    next_ns: int = 0

    def due(self, t_ns: int) -> bool:
        """True (once) when ``t_ns`` reaches the next sampling instant."""
        if t_ns < self.next_ns:
            return False
        self.next_ns = (t_ns // self.period_ns + 1) * self.period_ns
        return True


@dataclass(frozen=True)
class JointStateSample:
    """sensor_msgs/JointState content: arm joints then wheels."""

    stamp_ns: int
    names: tuple[str, ...]
    position: np.ndarray   # rad
    velocity: np.ndarray   # rad/s
    effort: np.ndarray     # N m (applied motor torque)


@dataclass(frozen=True)
class PoseSample:
    """A pose in ``world``: position (m) and quaternion (x, y, z, w)."""

    stamp_ns: int
    p_world_m: np.ndarray
    quat_xyzw: np.ndarray


@dataclass(frozen=True)
class BaseFixSample:
    """geometry_msgs/PoseWithCovarianceStamped content: a noisy absolute base pose."""

    stamp_ns: int
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    covariance: np.ndarray  # 6x6, (x, y, z, roll, pitch, yaw), row-major on the wire


class DelayLine:
    """Holds samples until ``latency_ns`` after their stamp (a localization pipeline's delay)."""

    def __init__(self, latency_ns: int) -> None:
        self.latency_ns = latency_ns
        self._queue: deque = deque()

    def push(self, sample) -> None:
        self._queue.append(sample)

    def pop_due(self, t_ns: int) -> list:
        out = []
        while self._queue and self._queue[0].stamp_ns + self.latency_ns <= t_ns:
            out.append(self._queue.popleft())
        return out


def fix_covariance(sigma_xy_m: float, sigma_yaw_rad: float) -> np.ndarray:
    """6x6 covariance of the fix: x, y, yaw measured; z, roll, pitch fixed by the planar base (0)."""
    cov = np.zeros((6, 6))
    cov[0, 0] = cov[1, 1] = sigma_xy_m ** 2
    cov[5, 5] = sigma_yaw_rad ** 2
    return cov
