"""The estimator's core: joint states and pose fixes in, one consistent robot-state snapshot out.

The paper's feedback (Section 2, end): "the pose of the mobile robot determined through a
localization algorithm and the forward kinematics of the arm". Here:

- localisation: ``BasePoseEKF`` (mmpc.estimator.ekf), predicting with the wheel odometry of
  each joint state and correcting with the (late, slower) pose fixes;
- forward kinematics: ``RobotModel.fk_world_ee`` of the estimated base pose and the
  measured q, R_E^I = R_b^I R_E^b (eq. 15's note), p_world_ee likewise.

Every valid joint state yields a snapshot stamped with exactly that joint state's stamp
(the planner's command echoes it as ``state_stamp``). Invalid input is dropped and counted by
reason, including samples stamped ahead of the caller's clock (``max_future_s``: one accepted
future stamp would make every real sample after it "not after the previous one"); a time base
that jumps back for good (a restarted lockstep plant) restarts the filter
(``reset_after_backwards``); missing streams make the estimator stale (no snapshots) until
they return.
No zenoh here: plain numbers in, dataclasses out.
"""
from __future__ import annotations

import collections
import dataclasses
import math
from typing import Sequence

import numpy as np
import numpy.typing as npt

from mmpc.estimator.ekf import BasePoseEKF, FixDecision
from mmpc.estimator.odometry import WheelOdometry
from mmpc.estimator.params import EstimatorParams
from mmpc.model.pose import rot_from_quat, vec9
from mmpc.model.robot import RobotModel

__all__ = ["Estimator", "EstimatorSnapshot", "Rejection"]

NS_PER_S = 1_000_000_000


class Rejection:
    """Why an input was dropped (the keys of ``Estimator.rejections``)."""

    JOINT_COUNT = "joint_states: wrong number of joints"
    JOINT_NAMES = "joint_states: unexpected or duplicate joint names"
    LENGTHS = "joint_states: position/velocity length differs from name"
    NON_FINITE = "joint_states: NaN or infinite value"
    STAMP = "joint_states: stamp not after the previous one"
    FUTURE = "joint_states: stamped ahead of the clock by more than max_future_s"
    FIX_NON_FINITE = "base_pose_fix: NaN or infinite value"
    FIX_QUATERNION = "base_pose_fix: zero quaternion"
    FIX_FRAME = "base_pose_fix: unexpected frame_id"
    FIX_TOO_OLD = "base_pose_fix: older than the history"
    FIX_DUPLICATE = "base_pose_fix: duplicate stamp"
    FIX_FUTURE = "base_pose_fix: stamped ahead of the clock by more than max_future_s"
    FIX_GATED = "base_pose_fix: failed the Mahalanobis gate"


@dataclasses.dataclass(frozen=True)
class EstimatorSnapshot:
    """The robot's state at ``stamp_ns`` (the stamp of the joint state it comes from)."""

    stamp_ns: int
    base_pose: np.ndarray            # (x_m, y_m, yaw_rad) of base_link in world
    base_covariance: np.ndarray      # 3x3, same order
    base_twist: np.ndarray           # u = (forward m/s, left m/s, yaw rad/s) in base_link, eq. (1)
    base_twist_covariance: np.ndarray
    q: np.ndarray                    # arm joint angles (rad), RobotModel.arm_joint_names order
    qdot: np.ndarray                 # rad/s
    wheel_angle_rad: np.ndarray      # RobotModel.wheel_joint_names (= WHEEL_ORDER)
    wheel_speed_rad_s: np.ndarray
    p_world_ee: np.ndarray           # (3,)
    R_world_ee: np.ndarray           # 3x3
    p_world_ee_covariance: np.ndarray  # 3x3, from the base pose's covariance (q taken as exact)

    @property
    def theta_world_ee(self) -> np.ndarray:
        """f(R_world_ee), eq. (4): the columns stacked."""
        return vec9(self.R_world_ee)


class Estimator:
    """Localisation (EKF) + forward kinematics, with input validation and staleness.

    - ``on_joint_state(stamp_ns, names, position, velocity, received_ns=None, source=None)`` -> snapshot or None
    - ``on_fix(stamp_ns, position_xyz, quat_xyzw, covariance_6x6=None, frame_id=None, now_ns=None)`` -> decision
    - ``check_stale(now_ns)`` -> True if stale (call it periodically with the node's clock)
    - ``snapshot()`` -> the newest snapshot, or None while stale or not initialised
    - ``status(rejected_before)`` -> level, message and counters for diagnostics
    - ``take_events()`` -> what happened since the last call, for the node to announce: ``reset``,
      ``stale`` (once it has published), ``fresh`` (after a ``stale``)
    - ``report()`` -> ``status`` since the last report; ``report_due``: one is owed now (the
      staleness changed, or an input was rejected after an OK report), not at the next period
    """

    def __init__(self, model: RobotModel, params: EstimatorParams | None = None, *,
                 fix_frames: tuple[str, ...] = ("odom", "world"), compensate_delay: bool = True) -> None:
        self.model = model
        self.params = params or EstimatorParams()
        self.fix_frames = tuple(fix_frames)     # odom = world, the inertial frame (CONTRIBUTING.md)
        self._compensate_delay = compensate_delay
        self.ekf = BasePoseEKF(self.params, compensate_delay=compensate_delay)
        self._max_future_ns = int(round(self.params.max_future_s * NS_PER_S))
        self.odometry = WheelOdometry(model.H, self.params.noise)
        self.joint_names: tuple[str, ...] = tuple(model.arm_joint_names) + tuple(model.wheel_joint_names)
        self._n_arm = len(model.arm_joint_names)
        self._index_cache: dict[tuple[str, ...], np.ndarray | None] = {}
        self.rejections: collections.Counter[str] = collections.Counter()
        self.joint_states_accepted = 0
        self.fix_covariance_fallbacks = 0
        self._last_js_ns: int | None = None           # stamp of the newest valid joint state
        self._last_js_received_ns: int | None = None  # its arrival, on the caller's clock
        self._last_fix_ns: int | None = None
        self._stale_reasons: list[str] = ["no pose fix yet"]
        self._snapshot: EstimatorSnapshot | None = None
        self.stale_episodes = 0
        self.snapshots = 0              # snapshots produced so far
        self._behind: tuple[object, int, int] | None = None  # (source, stamp, n) of the run of samples behind it
        self.time_base_resets = 0
        self.last_reset: str = ""
        self.events: list[tuple[str, str]] = []  # what happened, for the node to announce: ("reset", why)
        self._stale_announced = False   # a "stale" event went out: its "fresh" is owed
        # what the last report() said: the staleness (None: no report yet), the level, the rejections
        self._reported: tuple[bool | None, str] = (None, "OK")
        self._rejected_at_report = 0
        self.max_lead_ns: int | None = None  # largest stamp - received_ns of an accepted joint state

    # ---------------------------------------------------------------- joint states
    def on_joint_state(self, stamp_ns: int, names: Sequence[str], position: npt.ArrayLike,
                       velocity: npt.ArrayLike, received_ns: int | None = None,
                       source: object = None) -> EstimatorSnapshot | None:
        """Validate, predict the base pose with the wheel odometry, run FK.

        ``received_ns``: the arrival time on the clock later given to ``check_stale`` (the
        node's clock; default the stamp, and then no ``future`` check). ``source``: who
        published it (the node passes the publisher's gid), for the time-base reset. Returns
        the snapshot for ``stamp_ns``, or None if the sample was rejected or the estimator is
        stale / not yet initialised.
        """
        stamp_ns = int(stamp_ns)
        idx = self._joint_index(tuple(names))
        if isinstance(idx, str):
            self._reject(idx)
            return None
        pos = np.asarray(position, dtype=float).reshape(-1)
        vel = np.asarray(velocity, dtype=float).reshape(-1)
        if pos.size != len(names) or vel.size != len(names):
            self._reject(Rejection.LENGTHS)
            return None
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
            self._reject(Rejection.NON_FINITE)
            return None
        if received_ns is not None and stamp_ns - int(received_ns) > self._max_future_ns:
            self._reject(Rejection.FUTURE)
            return None
        if self._last_js_ns is not None and stamp_ns <= self._last_js_ns:
            if not self._time_base_jumped(stamp_ns, source):
                self._reject(Rejection.STAMP)
                return None
            self._restart(f"joint_states stamped {(self._last_js_ns - stamp_ns) / NS_PER_S:.3f} s before the "
                          f"newest accepted one, {self.params.reset_after_backwards} in a row: new time base")
        self._behind = None
        if received_ns is not None:
            lead = stamp_ns - int(received_ns)
            self.max_lead_ns = lead if self.max_lead_ns is None else max(self.max_lead_ns, lead)
        pos, vel = pos[idx], vel[idx]
        q, qdot = pos[:self._n_arm], vel[:self._n_arm]
        wheel_angle, omega = pos[self._n_arm:], vel[self._n_arm:]

        self._last_js_ns = stamp_ns
        self._last_js_received_ns = stamp_ns if received_ns is None else int(received_ns)
        self.joint_states_accepted += 1
        u, Sigma_u = self.odometry.twist(omega)
        self.ekf.predict(stamp_ns, u, Sigma_u)
        self._update_stale(self._last_js_received_ns)
        est = self.ekf.estimate()
        if est is None or self._stale_reasons:
            self._snapshot = None
            return None
        base_pose, P = est
        p_world_ee, R_world_ee = self.model.fk_world_ee(base_pose, q)
        # d p_world_ee / d (x, y, yaw): [I2 | e_z x (p_ee - p_base)] on the xy rows; z does not move
        J = np.zeros((3, 3))
        J[0, 0] = J[1, 1] = 1.0
        J[0, 2] = -(p_world_ee[1] - base_pose[1])
        J[1, 2] = p_world_ee[0] - base_pose[0]
        self._snapshot = EstimatorSnapshot(
            stamp_ns=stamp_ns, base_pose=base_pose, base_covariance=P, base_twist=u, base_twist_covariance=Sigma_u,
            q=q, qdot=qdot, wheel_angle_rad=wheel_angle, wheel_speed_rad_s=omega,
            p_world_ee=p_world_ee, R_world_ee=R_world_ee, p_world_ee_covariance=J @ P @ J.T)
        self.snapshots += 1
        return self._snapshot

    def _time_base_jumped(self, stamp_ns: int, source: object) -> bool:
        """Another joint state behind the newest accepted one: has the time base jumped back?

        Yes once ``reset_after_backwards`` of them came in a row from one source, each after
        the one before (a stream on its own clock), with no in-order sample in between.
        """
        run = self._behind
        n = run[2] + 1 if run is not None and run[0] == source and stamp_ns > run[1] else 1
        self._behind = (source, stamp_ns, n)
        return n >= self.params.reset_after_backwards

    def _restart(self, why: str) -> None:
        """Forget the filter and the stream's history (the next fix re-initialises the pose)."""
        self.ekf = BasePoseEKF(self.params, compensate_delay=self._compensate_delay)
        self._last_js_ns = self._last_js_received_ns = self._last_fix_ns = None
        self._snapshot = None
        self.time_base_resets += 1
        self.last_reset = why
        self.events.append(("reset", why))

    def take_events(self) -> list[tuple[str, str]]:
        """What happened since the last call, oldest first: ``reset`` (the time base jumped, the filter
        restarted), ``stale`` (the reasons; only once it has published) and ``fresh`` (after a ``stale``)."""
        out, self.events = self.events, []
        return out

    def _joint_index(self, names: tuple[str, ...]) -> np.ndarray | str:
        """Permutation taking the message's order to ``joint_names``, or a rejection reason."""
        if names in self._index_cache:
            idx = self._index_cache[names]
        else:
            idx = None
            if len(names) == len(self.joint_names) and len(set(names)) == len(names) \
                    and set(names) == set(self.joint_names):
                where = {n: i for i, n in enumerate(names)}
                idx = np.array([where[n] for n in self.joint_names])
            if len(self._index_cache) < 16:
                self._index_cache[names] = idx
        if idx is not None:
            return idx
        return Rejection.JOINT_COUNT if len(names) != len(self.joint_names) else Rejection.JOINT_NAMES

    # ---------------------------------------------------------------- pose fixes
    def on_fix(self, stamp_ns: int, position_xyz: npt.ArrayLike, quat_xyzw: npt.ArrayLike,
               covariance_6x6: Sequence[float] | None = None, frame_id: str | None = None,
               now_ns: int | None = None) -> str:
        """A pose fix (geometry_msgs/PoseWithCovariance's fields): returns what became of it.

        ``now_ns``: the node's clock (as ``received_ns`` of the joint states); a fix stamped
        more than ``max_future_s`` after it is refused (``rejected: future``): it would wait
        in the filter for ever and hide the fixes' silence from the staleness check.

        The yaw is the heading of the fix's rotation (atan2 of its first column); the
        covariance used is the (x, y, yaw) block of the 6x6 one (ROS order x, y, z, rx, ry,
        rz) when ``params.use_fix_covariance`` and it is a valid covariance, else the params'.
        """
        p = np.asarray(position_xyz, dtype=float).reshape(-1)
        quat = np.asarray(quat_xyzw, dtype=float).reshape(-1)
        if frame_id is not None and frame_id not in self.fix_frames:
            self.rejections[Rejection.FIX_FRAME] += 1
            return "rejected: frame"
        if p.size != 3 or quat.size != 4 or not (np.all(np.isfinite(p)) and np.all(np.isfinite(quat))):
            self.rejections[Rejection.FIX_NON_FINITE] += 1
            return "rejected: non-finite"
        if np.linalg.norm(quat) < 1e-9:
            self.rejections[Rejection.FIX_QUATERNION] += 1
            return "rejected: quaternion"
        if now_ns is not None and int(stamp_ns) - int(now_ns) > self._max_future_ns:
            self.rejections[Rejection.FIX_FUTURE] += 1
            return "rejected: future"
        R = rot_from_quat(quat)
        z = np.array([p[0], p[1], math.atan2(R[1, 0], R[0, 0])])
        R_fix = self._fix_covariance(covariance_6x6)
        decision, _ = self.ekf.add_fix(int(stamp_ns), z, R_fix)
        if decision == FixDecision.TOO_OLD:
            self.rejections[Rejection.FIX_TOO_OLD] += 1
        elif decision == FixDecision.DUPLICATE:
            self.rejections[Rejection.FIX_DUPLICATE] += 1
        else:
            self._last_fix_ns = int(stamp_ns) if self._last_fix_ns is None else max(self._last_fix_ns, int(stamp_ns))
        return decision

    def _fix_covariance(self, covariance_6x6: Sequence[float] | None) -> np.ndarray | None:
        if not self.params.use_fix_covariance or covariance_6x6 is None:
            return None
        c = np.asarray(covariance_6x6, dtype=float).reshape(-1)
        if c.size == 36:
            block = c.reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]
            if np.all(np.isfinite(block)) and np.allclose(block, block.T):
                try:
                    np.linalg.cholesky(block)
                    return block
                except np.linalg.LinAlgError:
                    pass
        self.fix_covariance_fallbacks += 1
        return None

    # ---------------------------------------------------------------- staleness
    def check_stale(self, now_ns: int) -> bool:
        """Re-evaluate staleness at ``now_ns`` (the clock of ``received_ns``); True if stale.

        Joint states: silence since the newest one's arrival. Fixes: the newest fix's stamp
        against the newest joint state's stamp (both sensor time, whatever the clock).
        """
        self._update_stale(int(now_ns))
        if self._stale_reasons:
            self._snapshot = None
        return bool(self._stale_reasons)

    def _update_stale(self, now_ns: int) -> None:
        p = self.params
        reasons = []
        js_received_ns = self._last_js_received_ns  # set with _last_js_ns
        if self._last_js_ns is None or js_received_ns is None:
            reasons.append("no joint state yet")
        elif (now_ns - js_received_ns) / NS_PER_S > p.joint_states_timeout_s:
            reasons.append(f"joint_states silent for {(now_ns - js_received_ns) / NS_PER_S:.2f} s "
                           f"(> {p.joint_states_timeout_s} s)")
        if self._last_fix_ns is None:
            reasons.append("no pose fix yet")
        elif self._last_js_ns is not None and (self._last_js_ns - self._last_fix_ns) / NS_PER_S > p.fix_timeout_s:
            reasons.append(f"base_pose_fix silent for {(self._last_js_ns - self._last_fix_ns) / NS_PER_S:.2f} s "
                           f"(> {p.fix_timeout_s} s)")
        if self._last_fix_ns is not None and not self.ekf.initialized:
            reasons.append("base pose unknown (waiting for a fix after a joint-state gap)")
        if reasons and not self._stale_reasons and self.snapshots:      # a stale episode begins
            self.stale_episodes += 1
            self.events.append(("stale", "; ".join(reasons)))
            self._stale_announced = True
        elif not reasons and self._stale_reasons and self._stale_announced:
            self.events.append(("fresh", ""))
            self._stale_announced = False
        self._stale_reasons = reasons

    @property
    def stale(self) -> bool:
        return bool(self._stale_reasons)

    @property
    def stale_reasons(self) -> list[str]:
        return list(self._stale_reasons)

    # ---------------------------------------------------------------- outputs
    def snapshot(self) -> EstimatorSnapshot | None:
        """The newest snapshot (None while stale or before the first fix)."""
        return self._snapshot

    def _reject(self, reason: str) -> None:
        self.rejections[reason] += 1

    def rejected_total(self) -> int:
        """Every input dropped so far (joint states, fixes, gated fixes)."""
        return sum(self.rejections.values()) + self.ekf.counts[FixDecision.REJECTED]

    @property
    def report_due(self) -> bool:
        """Is a report owed now rather than at the next periodic one: the staleness changed since the
        last ``report()`` (or there was none), or an input was rejected since an OK one."""
        stale_reported, level = self._reported
        return self.stale != stale_reported or (level == "OK" and self.rejected_total() > self._rejected_at_report)

    def report(self) -> dict:
        """``status`` for the node's diagnostics: WARN for the rejections since the last report."""
        st = self.status(self._rejected_at_report)
        self._rejected_at_report = self.rejected_total()
        self._reported = (self.stale, st["level"])
        return st

    def status(self, rejected_before: int | None = None) -> dict:
        """Diagnostics: ``level`` ("OK", "WARN", "ERROR"), ``message`` and string ``values``.

        WARN when inputs were rejected since ``rejected_before`` (a ``rejected_total()`` the
        caller kept from its previous report), or before the first snapshot; ERROR while stale.
        """
        counts = self.ekf.counts
        total = self.rejected_total()
        new = total - (rejected_before or 0)
        if self._stale_reasons and self.snapshots == 0:
            level, message = "WARN", "starting: " + "; ".join(self._stale_reasons)
        elif self._stale_reasons:
            level, message = "ERROR", "stale: " + "; ".join(self._stale_reasons)
        elif new > 0:
            level, message = "WARN", f"running; {new} input(s) rejected since the last report"
        else:
            level, message = "OK", "running"
        values = {
            "joint_states_accepted": str(self.joint_states_accepted),
            "snapshots": str(self.snapshots),
            "fixes_accepted": str(counts[FixDecision.ACCEPTED]),
            "fixes_init": str(counts[FixDecision.INIT]),
            "fixes_reset": str(counts[FixDecision.RESET]),
            "fix_covariance_fallbacks": str(self.fix_covariance_fallbacks),
            "last_fix_mahalanobis_d2": f"{self.ekf.last_fix_d2:.3f}",
            "gate_d2": f"{self.ekf.gate_d2:.3f}",
            "stale_episodes": str(self.stale_episodes),
            "time_base_resets": str(self.time_base_resets),
        }
        if self.last_reset:
            values["last_reset"] = self.last_reset
        if self.max_lead_ns is not None:
            values["joint_states_max_lead_s"] = f"{self.max_lead_ns / NS_PER_S:.4f}"
        rejected = dict(self.rejections)
        if counts[FixDecision.REJECTED]:
            rejected[Rejection.FIX_GATED] = counts[FixDecision.REJECTED]
        for reason, n in sorted(rejected.items()):
            if n:
                values["rejected " + reason] = str(n)
        snap = self._snapshot
        if snap is not None:
            values["base_std_xy_m"] = f"{math.sqrt(max(snap.base_covariance[0, 0], snap.base_covariance[1, 1])):.4f}"
            values["base_std_yaw_rad"] = f"{math.sqrt(snap.base_covariance[2, 2]):.5f}"
        return {"level": level, "message": message, "values": values}
