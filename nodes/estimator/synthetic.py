"""Synthetic sensor streams for the estimator's tests and benchmark: a base driven by a
known twist, its noisy wheel speeds at the joint-state rate, and noisy, late pose fixes.

The truth is integrated exactly for a twist held over each sample interval (the SE(2)
exponential, not the filter's mid-yaw step) plus the slip random walk of ``SensorNoise``;
wheel speeds are ``H u`` with the relative and absolute noise of ``SensorNoise``; fixes are
the true pose at their stamp plus noise, delivered ``fix_latency_s`` later.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Iterator

import numpy as np

from mmpc.estimator.ekf import wrap_angle
from mmpc.estimator.params import SensorNoise
from mmpc.model.mecanum import scale_to_wheel_limit

__all__ = ["OdomSample", "FixSample", "Drive", "simulate_drive", "default_twist", "se2_step",
           "JointStateSample", "arm_motion", "joint_states", "Q0_BENT", "PlanarTruthFK"]

NS_PER_S = 1_000_000_000


@dataclasses.dataclass(frozen=True)
class OdomSample:
    stamp_ns: int
    omega_rad_s: np.ndarray      # measured wheel speeds, WHEEL_ORDER
    pose_true: np.ndarray        # true (x, y, yaw) at stamp
    u_true: np.ndarray           # true twist over the interval ending at stamp


@dataclasses.dataclass(frozen=True)
class FixSample:
    stamp_ns: int                # when the fix was taken
    arrival_ns: int              # when it reaches the estimator
    z: np.ndarray                # measured (x, y, yaw)
    pose_true: np.ndarray


@dataclasses.dataclass(frozen=True)
class Drive:
    odom: list[OdomSample]
    fixes: list[FixSample]

    def events(self) -> Iterator[tuple[str, OdomSample | FixSample]]:
        """Samples in order of arrival: ("odom", s) or ("fix", s); at a tie the fix comes first."""
        arrivals = [(s.stamp_ns, 1, i) for i, s in enumerate(self.odom)] + \
                   [(f.arrival_ns, 0, i) for i, f in enumerate(self.fixes)]
        for _, kind, i in sorted(arrivals):
            yield ("fix", self.fixes[i]) if kind == 0 else ("odom", self.odom[i])


def se2_step(pose: np.ndarray, u: np.ndarray, dt_s: float) -> np.ndarray:
    """Exact pose after holding the body twist u for dt_s (the SE(2) exponential)."""
    x, y, yaw = pose
    u1, u2, u3 = u
    dyaw = u3 * dt_s
    if abs(dyaw) < 1e-9:
        a, b = dt_s, 0.5 * u3 * dt_s ** 2
    else:
        a, b = math.sin(dyaw) / u3, (1.0 - math.cos(dyaw)) / u3
    fx, fy = a * u1 - b * u2, b * u1 + a * u2        # displacement in the start frame
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([x + c * fx - s * fy, y + s * fx + c * fy, wrap_angle(yaw + dyaw)])


def default_twist(H: np.ndarray, omega_max_rad_s: float = 0.6) -> Callable[[float], np.ndarray]:
    """A smooth drive that uses all three base axes, scaled into the wheel-speed limit."""
    def u_of_t(t_s: float) -> np.ndarray:
        u = np.array([0.07 * math.cos(0.11 * t_s), 0.05 * math.sin(0.07 * t_s + 0.5), 0.15 * math.sin(0.05 * t_s)])
        return scale_to_wheel_limit(H, u, omega_max_rad_s)
    return u_of_t


def simulate_drive(H: np.ndarray, *, duration_s: float = 60.0, rate_hz: float = 100.0, fix_rate_hz: float = 10.0,
                   fix_latency_s: float = 0.1, noise: SensorNoise | None = None, seed: int = 0,
                   twist: Callable[[float], np.ndarray] | None = None,
                   start_pose: tuple[float, float, float] = (1.0, -0.5, 0.3), t0_ns: int = NS_PER_S) -> Drive:
    """A drive of ``duration_s`` seconds; the first odometry sample is at ``t0_ns``."""
    noise = noise or SensorNoise()
    rng = np.random.default_rng(seed)
    twist = twist or default_twist(H)
    dt_ns = int(round(NS_PER_S / rate_hz))
    fix_every = int(round(rate_hz / fix_rate_hz))
    latency_ns = int(round(fix_latency_s * NS_PER_S))
    slip_std = np.array([noise.slip_position_std_m_sqrt_s] * 2 + [noise.slip_yaw_std_rad_sqrt_s]) * math.sqrt(dt_ns / NS_PER_S)
    fix_std = np.array([noise.fix_position_std_m] * 2 + [noise.fix_yaw_std_rad])
    pose = np.array(start_pose, dtype=float)
    odom: list[OdomSample] = []
    fixes: list[FixSample] = []
    n = int(round(duration_s * rate_hz))
    for k in range(n + 1):
        stamp = t0_ns + k * dt_ns
        u = np.asarray(twist((stamp - t0_ns) / NS_PER_S), float)
        if k > 0:
            pose = se2_step(pose, u, dt_ns / NS_PER_S) + rng.normal(0.0, 1.0, 3) * slip_std
            pose[2] = wrap_angle(pose[2])
        omega = H @ u
        omega_meas = omega * (1.0 + noise.wheel_speed_rel_std * rng.normal(size=4)) \
            + noise.wheel_speed_abs_std_rad_s * rng.normal(size=4)
        odom.append(OdomSample(stamp, omega_meas, pose.copy(), u.copy()))
        if k % fix_every == 0:
            z = pose + fix_std * rng.normal(size=3)
            z[2] = wrap_angle(z[2])
            fixes.append(FixSample(stamp, stamp + latency_ns, z, pose.copy()))
    return Drive(odom, fixes)


@dataclasses.dataclass(frozen=True)
class JointStateSample:
    """A joint state as the plant publishes it, with the truth it came from."""

    stamp_ns: int
    names: tuple[str, ...]
    position: np.ndarray         # arm q then wheel angles, in ``names`` order
    velocity: np.ndarray         # arm qdot then measured wheel speeds
    q_true: np.ndarray
    pose_true: np.ndarray


Q0_BENT = np.array([0.0, 0.6, 0.0, 1.5, 0.0, 0.5, 0.0])   # a posture well inside the joint limits


def arm_motion(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(q, qdot): slow sinusoids about ``Q0_BENT`` (|qdot| < 0.1 rad/s)."""
    w = 0.2
    phase = np.arange(7) * 0.7
    return Q0_BENT + 0.3 * np.sin(w * t_s + phase), 0.3 * w * np.cos(w * t_s + phase)


def joint_states(drive: Drive, arm_joint_names: tuple[str, ...], wheel_joint_names: tuple[str, ...],
                 arm: Callable[[float], tuple[np.ndarray, np.ndarray]] = arm_motion) -> list[JointStateSample]:
    """The drive's odometry samples as joint states: arm from ``arm(t)``, wheels integrated."""
    names = tuple(arm_joint_names) + tuple(wheel_joint_names)
    t0 = drive.odom[0].stamp_ns
    wheel_angle = np.zeros(4)
    out = []
    for k, s in enumerate(drive.odom):
        if k > 0:
            wheel_angle = wheel_angle + s.omega_rad_s * (s.stamp_ns - drive.odom[k - 1].stamp_ns) / NS_PER_S
        q, qdot = arm((s.stamp_ns - t0) / NS_PER_S)
        out.append(JointStateSample(s.stamp_ns, names, np.concatenate([q, wheel_angle]),
                                    np.concatenate([qdot, s.omega_rad_s]), q, s.pose_true))
    return out


class PlanarTruthFK:
    """Pinocchio FK of the plant's planar URDF (world -> x -> y -> yaw -> base_link -> arm):
    the ground truth's end-effector pose, independent of ``RobotModel.fk_world_ee``."""

    def __init__(self, variant: str = "paper") -> None:
        import pinocchio as pin

        from mmpc.model.variants import urdf_path

        self._pin = pin
        self.model = pin.buildModelFromUrdf(str(urdf_path(variant, planar=True)))
        self.data = self.model.createData()
        self.ee = self.model.getFrameId("ee_link")
        self.arm_joint_names = tuple(f"wam_j{i}" for i in range(1, 8))

    def ee_pose(self, base_pose, q) -> tuple[np.ndarray, np.ndarray]:
        """(p_world_ee, R_world_ee) for the base pose (x_m, y_m, yaw_rad) and arm angles q."""
        pin, m = self._pin, self.model
        cfg = pin.neutral(m)
        cfg[m.joints[m.getJointId("base_x_joint")].idx_q] = base_pose[0]
        cfg[m.joints[m.getJointId("base_y_joint")].idx_q] = base_pose[1]
        i = m.joints[m.getJointId("base_yaw_joint")].idx_q
        cfg[i:i + 2] = math.cos(base_pose[2]), math.sin(base_pose[2])
        for name, angle in zip(self.arm_joint_names, q):
            cfg[m.joints[m.getJointId(name)].idx_q] = angle
        pin.framesForwardKinematics(m, self.data, cfg)
        M = self.data.oMf[self.ee]
        return M.translation.copy(), M.rotation.copy()
