"""The planner's goal: what a reference must be to replace it, validated once, at the boundary.

A reference (``reference`` topic, ``mmpc goal``, the params) becomes a :class:`Goal` only
through :func:`check_reference`: finite numbers, a rotation (||R^T R - I||_F within tolerance,
det R > 0, then projected onto SO(3)) or a unit quaternion (norm within tolerance), a frame the
planner knows, a position inside the NMPC's end-effector box. A goal is then trusted as it is
every period: nothing downstream checks it again.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mmpc.model.metrics import within_thresholds
from mmpc.model.pose import project_so3, rot_from_quat, vec9, zyx_from_rot
from mmpc.model.scenarios import resolve_goal
from mmpc.planner.params import PlannerParams, ReferenceChecks

__all__ = ["Goal", "ReferenceVerdict", "check_reference", "box_violation", "goal_from_params", "stage_cost",
           "ConvergenceHold"]


@dataclass(frozen=True)
class Goal:
    """The pose ``ee_link`` is driven to, in odom."""

    p_world_ee: np.ndarray  # (3,) m
    R_world_ee: np.ndarray  # (3, 3), a rotation
    source: str             # where it came from ("scenario 1", "params", "reference topic", ...)
    version: int            # 0 for the first goal, +1 for each accepted change

    def describe(self) -> str:
        p = ", ".join(f"{v:.4g}" for v in self.p_world_ee)
        a = ", ".join(f"{v:.4g}" for v in zyx_from_rot(self.R_world_ee))
        return f"p=[{p}] m, zyx=[{a}] rad ({self.source})"


@dataclass(frozen=True)
class ReferenceVerdict:
    accepted: bool
    reason: str  # why it was rejected, or the new goal described


def _finite(*arrays) -> bool:
    return all(bool(np.isfinite(np.asarray(a, float)).all()) for a in arrays)


def box_violation(p_world_ee: np.ndarray, lower_m: np.ndarray, upper_m: np.ndarray) -> str:
    """Why a position is outside the end-effector box of X (the real box, m), or ''."""
    bad = [i for i in range(3) if not lower_m[i] <= p_world_ee[i] <= upper_m[i]]
    if not bad:
        return ""
    axes = ", ".join(f"{'xyz'[i]}={p_world_ee[i]:.4g} m not in [{lower_m[i]:.4g}, {upper_m[i]:.4g}]" for i in bad)
    return f"position outside the end-effector box: {axes}"


def check_reference(p_world_ee, R_world_ee, quat_xyzw, frame_id: str, checks: ReferenceChecks,
                    box_lower_m: np.ndarray, box_upper_m: np.ndarray) -> tuple[np.ndarray, np.ndarray] | str:
    """(p, R on SO(3)) of a valid reference, else why it is not one (one line)."""
    p = np.asarray(p_world_ee, float).reshape(-1)
    if p.size != 3:
        return f"position has {p.size} entries (expected 3)"
    if frame_id not in checks.frames:
        return f"frame_id '{frame_id}' (expected one of {', '.join(repr(f) for f in checks.frames)})"
    if (R_world_ee is None) == (quat_xyzw is None):
        return "give exactly one of a rotation matrix and a quaternion"
    if not _finite(p) or not _finite(R_world_ee if quat_xyzw is None else quat_xyzw):
        return "NaN or infinite value"
    if quat_xyzw is not None:
        quat = np.asarray(quat_xyzw, float).reshape(-1)
        norm = float(np.linalg.norm(quat)) if quat.size == 4 else math.nan
        if quat.size != 4 or not abs(norm - 1.0) <= checks.quaternion_norm_tolerance:
            return f"quaternion norm {norm:.6g} is not 1 (tolerance {checks.quaternion_norm_tolerance:g})"
        R = rot_from_quat(quat)
    else:
        R = np.asarray(R_world_ee, float)
        if R.shape != (3, 3):
            return f"rotation has shape {R.shape} (expected 3x3)"
        dev = float(np.linalg.norm(R.T @ R - np.eye(3)))
        if not dev <= checks.rotation_tolerance or np.linalg.det(R) <= 0.0:
            return (f"not a rotation: ||R^T R - I|| = {dev:.3g} (tolerance {checks.rotation_tolerance:g}), "
                    f"det R = {np.linalg.det(R):.4g}")
        R = project_so3(R)
    outside = box_violation(p, box_lower_m, box_upper_m)
    return outside if outside else (p.copy(), R)


def goal_from_params(params: PlannerParams, launch_scenario: dict | None = None) -> Goal:
    """The first goal: ``params.goal``, else the launch file's scenario, else Table 1's ``params.scenario``
    (:func:`mmpc.model.scenarios.resolve_goal`, the one resolution)."""
    g = params.goal
    p, R, source = resolve_goal(launch_scenario, None if g is None else g.p_world_m, None if g is None else g.zyx_rad,
                                params.scenario, params.variant)
    return Goal(p, R, source, 0)


def stage_cost(p_world_ee, R_world_ee, goal: Goal, Q_p: float = 2.0, Q_theta: float = 15.0) -> float:
    """The tracking part of a stage of eq. (13): Q_p |E^p|^2 + Q_theta |E^theta|^2 with the
    9-vector error of eq. (14), E^theta = f(I) - f(R^T R_r) (scalar weights, as Section 4)."""
    e_p = np.asarray(p_world_ee, float) - goal.p_world_ee
    e_th = vec9(np.eye(3)) - vec9(np.asarray(R_world_ee, float).T @ goal.R_world_ee)
    return float(Q_p * e_p @ e_p + Q_theta * e_th @ e_th)


class ConvergenceHold:
    """Section 4's criterion on the feedback: both errors below their thresholds (strictly,
    :func:`mmpc.model.metrics.within_thresholds`) for ``hold_ns`` of stamp time -> converged,
    once a goal (:meth:`rearm` when the goal changes)."""

    def __init__(self, position_threshold_m: float, orientation_threshold: float, hold_ns: int) -> None:
        self.position_threshold_m = position_threshold_m
        self.orientation_threshold = orientation_threshold
        self.hold_ns = hold_ns
        self.converged = False
        self._below_since_ns: int | None = None

    def rearm(self) -> None:
        self.converged = False
        self._below_since_ns = None

    def update(self, stamp_ns: int, e_p: float, e_theta: float) -> bool:
        """True at the sample where the goal becomes converged (once)."""
        if within_thresholds(e_p, e_theta, self.position_threshold_m, self.orientation_threshold):
            if self._below_since_ns is None:
                self._below_since_ns = stamp_ns
            if not self.converged and stamp_ns - self._below_since_ns >= self.hold_ns:
                self.converged = True
                return True
        else:
            self._below_since_ns = None  # the hold restarts; once reported, `converged` stays for this goal
        return False
