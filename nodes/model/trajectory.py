"""A time-stamped end-effector trajectory: waypoints, interpolation, the preview, validation.

    traj = Trajectory.from_mapping(yaml_section, source="track_circle.yaml: trajectory")
    traj.check(box_lower_m, box_upper_m, limits)        # refuses, one line, what cannot be tracked
    P, R = traj.preview(t_s, tau_s, N)                  # r(t + j tau), j = 0..N: (N+1, 3), (N+1, 3, 3)

Position: a cubic Hermite spline through the waypoints (``interpolation: cubic``, C1; the
tangents are Catmull-Rom's, (p_{i+1} - p_{i-1}) / (t_{i+1} - t_{i-1}), zero at the two ends of
an open path so it starts and stops at rest, wrapped round the seam of a closed one), or
piecewise linear (``linear``). Orientation: the geodesic of SO(3) between consecutive
waypoints (slerp, R_i exp(s log(R_i^T R_{i+1}))), with the position's time parameter s.

Time is seconds from the trajectory's start (``t_s`` of the waypoints; the first is 0 after
:meth:`Trajectory.from_mapping` shifts them). Before it the first pose is held, after its end
the last. ``repeat: n`` runs a closed path (last pose = first pose) n times.

Validation (:meth:`Trajectory.check`, at load time): every pose inside the box (the OCP's,
backed off: eq. 15c), the linear and angular speeds of the reference within what U can
give at all (:class:`TrajectoryLimits`): such trajectories are refused; one inside those
bounds may still ask more than the robot can give in some posture, and is then tracked as
closely as the constraints allow, the shortfall measured from the log (``mmpc report``,
``mmpc bench --track``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mmpc.errors import ConfigError
from mmpc.model.pose import is_rotation, project_so3, rot_from_quat, rot_zyx, rotation_angle

__all__ = ["Trajectory", "TrajectoryLimits", "slerp", "so3_log", "so3_exp", "load_trajectory"]

Interpolation = Literal["cubic", "linear"]
#: sampling step of the validation (s): speeds by central differences at this step
CHECK_STEP_S = 0.01
_CLOSED_TOL = 1e-9


# --------------------------------------------------------------------------- SO(3)
def so3_log(R: np.ndarray) -> np.ndarray:
    """The rotation vector w (axis * angle, |w| <= pi) with exp(S(w)) = R."""
    R = np.asarray(R, float)
    angle = rotation_angle(R)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-9:
        return 0.5 * v
    if math.pi - angle < 1e-6:  # about a half turn: the axis from R + I
        M = R + np.eye(3)
        axis = M[:, int(np.argmax(np.linalg.norm(M, axis=0)))]
        return angle * axis / np.linalg.norm(axis)
    return angle / (2.0 * math.sin(angle)) * v


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues: exp(S(w)) for a rotation vector w."""
    w = np.asarray(w, float)
    angle = float(np.linalg.norm(w))
    S = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if angle < 1e-9:
        return np.eye(3) + S
    return np.eye(3) + math.sin(angle) / angle * S + (1.0 - math.cos(angle)) / angle ** 2 * (S @ S)


def _so3_exp_many(W: np.ndarray) -> np.ndarray:
    """Rodrigues for each row of W (n, 3): (n, 3, 3)."""
    angle = np.linalg.norm(W, axis=1)
    S = np.zeros((W.shape[0], 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -W[:, 2], W[:, 1], -W[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = W[:, 2], -W[:, 1], W[:, 0]
    small = angle < 1e-9
    safe = np.where(small, 1.0, angle)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / safe ** 2)
    return np.eye(3) + a[:, None, None] * S + b[:, None, None] * (S @ S)


def slerp(R0: np.ndarray, R1: np.ndarray, s: float) -> np.ndarray:
    """The point a fraction s of the way along the geodesic from R0 to R1: R0 exp(s log(R0^T R1))."""
    return np.asarray(R0, float) @ so3_exp(s * so3_log(np.asarray(R0, float).T @ np.asarray(R1, float)))


# --------------------------------------------------------------------------- limits
@dataclass(frozen=True)
class TrajectoryLimits:
    """The speeds of the end effector that U can give at all (bounds over every posture).

    Linear: the base's top speed (wheels at omega_max: omega_max r along an axis) plus its yaw
    rate times the farthest the tool gets from the base's centre, plus each joint's speed
    limit times the largest distance of the tool from that joint (the arm stretched out).
    Angular: the base's top yaw rate plus the joints' speed limits summed.
    """

    max_speed_m_s: float
    max_angular_speed_rad_s: float

    @classmethod
    def from_robot(cls, robot) -> "TrajectoryLimits":
        H = np.asarray(robot.H, float)
        omega = float(robot.omega_max_rad_s)
        qdot = np.asarray(robot.qdot_max_rad_s, float)
        v_base = omega / float(np.max(np.abs(H[:, 0])))              # |H u|_inf <= omega_max, u = (v, 0, 0)
        w_base = omega / float(np.max(np.abs(H[:, 2])))              # u = (0, 0, w)
        q0 = np.zeros(7)                                             # the arm stretched (straight up)
        poses = robot.link_poses_base(q0)
        p_ee, _ = robot.fk_base_ee(q0)
        joints = [f"wam_link{i}" for i in range(1, 8)]
        reach = np.array([np.linalg.norm(p_ee - poses[name][0]) for name in joints])
        mount, _ = robot.mount_transform()
        r_base = float(np.linalg.norm(np.asarray(mount, float)[:2])) + float(reach[0])   # tool from the base centre
        return cls(max_speed_m_s=v_base + w_base * r_base + float(qdot @ reach),
                   max_angular_speed_rad_s=w_base + float(np.sum(qdot)))


# --------------------------------------------------------------------------- the trajectory
class Trajectory:
    """Poses of ``ee_link`` in odom at times ``t_s`` (seconds from the start), interpolated."""

    def __init__(self, t_s, p_world_ee, R_world_ee, interpolation: Interpolation = "cubic", repeat: int = 1,
                 source: str = "trajectory") -> None:
        t = np.asarray(t_s, float).reshape(-1)
        P = np.asarray(p_world_ee, float).reshape(-1, 3)
        R = np.asarray(R_world_ee, float).reshape(-1, 3, 3)
        if not (t.size >= 2 and P.shape[0] == t.size and R.shape[0] == t.size):
            raise ConfigError(f"{source}: expected at least 2 waypoints, each with a time, a position and an "
                              f"orientation (got {t.size} times, {P.shape[0]} positions, {R.shape[0]} orientations)")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(P)) and np.all(np.isfinite(R))):
            raise ConfigError(f"{source}: a waypoint has a NaN or infinite value")
        if np.any(np.diff(t) <= 0.0):
            i = int(np.flatnonzero(np.diff(t) <= 0.0)[0])
            raise ConfigError(f"{source}: waypoint {i + 1} has t_s={t[i + 1]:g}, not after waypoint {i}'s {t[i]:g} "
                              "(times must increase)")
        for i, Ri in enumerate(R):
            if not is_rotation(Ri, tol=1e-6):
                raise ConfigError(f"{source}: waypoint {i}'s orientation is not a rotation")
        if interpolation not in ("cubic", "linear"):
            raise ConfigError(f"{source}: key 'interpolation': {interpolation!r} (expected cubic or linear)")
        self.closed = bool(np.linalg.norm(P[-1] - P[0]) < _CLOSED_TOL and rotation_angle(R[-1], R[0]) < 1e-9)
        if not (isinstance(repeat, int) and repeat >= 1):
            raise ConfigError(f"{source}: key 'repeat': {repeat!r} (expected an integer >= 1)")
        if repeat > 1 and not self.closed:
            raise ConfigError(f"{source}: key 'repeat': {repeat} passes need a closed path "
                              "(the last waypoint's pose equal to the first's)")
        self.t_s, self.p_world_ee, self.R_world_ee = t - t[0], P, project_so3(R)
        self.interpolation, self.repeat, self.source = interpolation, repeat, source
        self.period_s = float(self.t_s[-1])
        self._tangents = self._catmull_rom_tangents() if interpolation == "cubic" else None
        # the relative rotation of each segment, once: R_i^T R_{i+1} = exp(S(w_i))
        self._w_seg = np.array([so3_log(self.R_world_ee[i].T @ self.R_world_ee[i + 1]) for i in range(t.size - 1)])

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_mapping(cls, data: Any, source: str = "trajectory", base_dir: Path | None = None) -> "Trajectory":
        """From a YAML section: ``{waypoints: [{t_s, p_world_m, zyx_rad | quat_xyzw}, ...], interpolation,
        repeat, frame}`` or ``{file: other.yaml}`` (a file with such a section, or the section itself)."""
        from mmpc.model.scenarios import parse_number

        if not isinstance(data, dict):
            raise ConfigError(f"{source}: expected a mapping with 'waypoints' (or 'file'), got {type(data).__name__}")
        if "file" in data:
            extra = set(data) - {"file"}
            if extra:
                raise ConfigError(f"{source}: key 'file' comes alone (also got {', '.join(sorted(extra))})")
            path = Path(str(data["file"]))
            if not path.is_absolute() and base_dir is not None:
                path = base_dir / path
            return load_trajectory(path)
        known = {"waypoints", "interpolation", "repeat", "frame"}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"{source}: unknown key(s) {', '.join(sorted(unknown))} (expected {', '.join(sorted(known))})")
        frame = data.get("frame", "odom")
        if frame not in ("odom", "world"):
            raise ConfigError(f"{source}: key 'frame': {frame!r} (expected odom)")
        wps = data.get("waypoints")
        if not isinstance(wps, list):
            raise ConfigError(f"{source}: key 'waypoints': expected a list of {{t_s, p_world_m, zyx_rad}}")
        t, P, R = [], [], []
        for i, wp in enumerate(wps):
            where = f"{source}: waypoints[{i}]"
            if not isinstance(wp, dict) or "t_s" not in wp or "p_world_m" not in wp:
                raise ConfigError(f"{where}: expected a mapping with t_s, p_world_m and zyx_rad or quat_xyzw")
            if ("zyx_rad" in wp) == ("quat_xyzw" in wp):
                raise ConfigError(f"{where}: give exactly one of zyx_rad and quat_xyzw")
            unknown = set(wp) - {"t_s", "p_world_m", "zyx_rad", "quat_xyzw"}
            if unknown:
                raise ConfigError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}")
            t.append(parse_number(wp["t_s"], f"{where}.t_s"))
            p = [parse_number(v, f"{where}.p_world_m") for v in _seq(wp["p_world_m"], 3, f"{where}.p_world_m")]
            P.append(p)
            if "zyx_rad" in wp:
                a = [parse_number(v, f"{where}.zyx_rad") for v in _seq(wp["zyx_rad"], 3, f"{where}.zyx_rad")]
                R.append(rot_zyx(*a))
            else:
                quat = np.array([parse_number(v, f"{where}.quat_xyzw") for v in _seq(wp["quat_xyzw"], 4, f"{where}.quat_xyzw")])
                if abs(float(np.linalg.norm(quat)) - 1.0) > 1e-2:
                    raise ConfigError(f"{where}.quat_xyzw: norm {np.linalg.norm(quat):.4g} is not 1")
                R.append(rot_from_quat(quat))
        repeat = data.get("repeat", 1)
        return cls(t, P, R, interpolation=data.get("interpolation", "cubic"), repeat=repeat, source=source)

    # ------------------------------------------------------------------ evaluation
    @property
    def duration_s(self) -> float:
        """From the first pose to the end of the last pass."""
        return self.period_s * self.repeat

    def pose(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """r(t): (p_world_ee (3,), R_world_ee (3, 3)); the first pose before 0, the last after the end."""
        P, R = self.sample([t_s])
        return P[0], R[0]

    def sample(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """r at each time of ``t_s``: (n, 3) and (n, 3, 3) (vectorised: it is on the planner's command path)."""
        t = np.clip(np.asarray(t_s, float).reshape(-1), 0.0, self.duration_s)
        if self.repeat > 1:   # the passes of a closed path: t within one, the end of the last kept at period_s
            t = np.where(t >= self.duration_s, self.period_s, np.fmod(t, self.period_s))
        i = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, self.t_s.size - 2)
        h = self.t_s[i + 1] - self.t_s[i]
        s = ((t - self.t_s[i]) / h)[:, None]
        p0, p1 = self.p_world_ee[i], self.p_world_ee[i + 1]
        if self._tangents is None:
            P = p0 + s * (p1 - p0)
        else:  # cubic Hermite basis
            m0, m1 = self._tangents[i] * h[:, None], self._tangents[i + 1] * h[:, None]
            s2, s3 = s * s, s * s * s
            P = (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1
        R = self.R_world_ee[i] @ _so3_exp_many(s * self._w_seg[i])        # the geodesic (slerp)
        return P, R

    def preview(self, t_s: float, tau_s: float, N: int) -> tuple[np.ndarray, np.ndarray]:
        """The OCP's per-stage references r(t + j tau), j = 0..N."""
        return self.sample(float(t_s) + float(tau_s) * np.arange(N + 1))

    def speeds(self, step_s: float = CHECK_STEP_S) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(times, |dp/dt| m/s, angular speed rad/s) over one pass, by differences at ``step_s``."""
        n = max(2, int(math.ceil(self.period_s / step_s)) + 1)
        t = np.linspace(0.0, self.period_s, n)
        P, R = self.sample(t)
        dt = np.diff(t)
        v = np.linalg.norm(np.diff(P, axis=0), axis=1) / dt
        w = np.array([rotation_angle(R[k + 1], R[k]) for k in range(n - 1)]) / dt
        return 0.5 * (t[1:] + t[:-1]), v, w

    # ------------------------------------------------------------------ validation
    def check(self, box_lower_m, box_upper_m, limits: TrajectoryLimits, box_name: str = "the end-effector box") -> None:
        """Raise ConfigError (one line) if a pose leaves the box or a speed is beyond ``limits``."""
        lo, hi = np.asarray(box_lower_m, float), np.asarray(box_upper_m, float)
        n = max(2, int(math.ceil(self.period_s / CHECK_STEP_S)) + 1)
        t = np.linspace(0.0, self.period_s, n)
        P, _ = self.sample(t)
        out = (P < lo) | (P > hi)
        if out.any():
            k, axis = (int(v[0]) for v in np.nonzero(out))
            raise ConfigError(f"{self.source}: leaves {box_name} at t={t[k]:.2f} s: {'xyz'[axis]}={P[k, axis]:.4g} m "
                              f"not in [{lo[axis]:.4g}, {hi[axis]:.4g}] (the OCP's constraint 15c): refused")
        tm, v, w = self.speeds()
        if np.max(v) > limits.max_speed_m_s:
            k = int(np.argmax(v))
            raise ConfigError(f"{self.source}: needs {v[k]:.3g} m/s at t={tm[k]:.2f} s, beyond the "
                              f"{limits.max_speed_m_s:.3g} m/s any posture can give within U (15d): refused; slow it down")
        if np.max(w) > limits.max_angular_speed_rad_s:
            k = int(np.argmax(w))
            raise ConfigError(f"{self.source}: needs {w[k]:.3g} rad/s of rotation at t={tm[k]:.2f} s, beyond the "
                              f"{limits.max_angular_speed_rad_s:.3g} rad/s U can give (15d): refused; slow it down")

    def describe(self) -> str:
        _, v, w = self.speeds()
        return (f"{self.t_s.size} waypoints, {self.interpolation}, {self.period_s:g} s x {self.repeat}, "
                f"peak {np.max(v):.3g} m/s, {np.max(w):.3g} rad/s ({self.source})")

    # ------------------------------------------------------------------ internals
    def _catmull_rom_tangents(self) -> np.ndarray:
        """dp/dt at each waypoint: central differences; at the ends zero (open) or across the seam (closed)."""
        t, P = self.t_s, self.p_world_ee
        n = t.size
        m = np.zeros((n, 3))
        for i in range(1, n - 1):
            m[i] = (P[i + 1] - P[i - 1]) / (t[i + 1] - t[i - 1])
        if self.closed and n > 2:
            T = t[-1]
            m[0] = m[-1] = (P[1] - P[-2]) / (t[1] + (T - t[-2]))
        return m


def load_trajectory(path: str | Path) -> Trajectory:
    """A trajectory file: a YAML mapping with a ``trajectory:`` section, the section itself, or a launch
    file whose planner has one (``nodes.planner.params.trajectory``)."""
    from mmpc.config import load_yaml

    path = Path(path)
    data = load_yaml(path)
    planner = ((data.get("nodes") or {}).get("planner") or {}).get("params") or {}
    if "trajectory" in data:
        data = data["trajectory"]
    elif isinstance(planner, dict) and "trajectory" in planner:   # a launch file's planner
        data = planner["trajectory"]
    return Trajectory.from_mapping(data, source=f"{path}: trajectory", base_dir=path.parent)


def _seq(value, n: int, where: str) -> list:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ConfigError(f"{where}: expected {n} numbers, got {value!r}")
    return list(value)
