"""The NMPC's prediction model f_mm, eq. (11), in CasADi SX, with robot.md's corrections.

State (20) = ``PredictionState``: p_world_ee (3), theta = f(R_world_ee) (9, the columns of
R_world_ee, eq. 4), q (7), yaw_rad (1). Control (10) = ``Control``: u = (u1, u2, u3) (forward
m/s, left m/s, yaw rate rad/s, in base_link, eq. 1) and qdot (7, rad/s).

    x_{k+1} = x_k + tau J_mm(x_k) [u_k; qdot_k]                                  (11)

with, R_b = Rz(yaw) (eq. 1's R_b^I), (x_E, y_E, .) = p_base_ee(q) and R = R_world_ee from theta:

    p_dot     = R_b [u1, u2, 0]^T + [psi; 0] u3 + R_b J_p(q) qdot,  psi = [R_b]_2x2 [-y_E, x_E]^T   (7)
    theta_dot = -Theta_3(R) u3 + (I_3 (x) R_b) J_theta(q) qdot,      Theta_3 = [S([R]_i) e_z]_i  (10)
    q_dot     = qdot,      yaw_dot = u3                                                         (1)

where J_a = [J_p; J_theta] = d[p_base_ee; f(R_base_ee)]/dq is the paper's analytical arm
Jacobian (its arm model, J_a := dT/dq), taken symbolically from the URDF chain (mmpc.model.symbolic).
Equation numbers follow robot.md and the project's briefs.

What is kept: the state p, theta of eq. (11), the analytical 12x7 arm Jacobian J_a, the
one-step explicit Euler discretisation of eq. (11), the base model of eq. (1), psi's form.
What is corrected (robot.md, "Where the paper's equations need care"):
  2. J_a is expressed in the arm's base frame: its position rows are rotated by R_b and
     each of its three orientation column blocks by R_b (the paper stacks it unrotated).
  3. the yaw-rate term of eq. (10) uses the columns of the end-effector's inertial rotation
     R = R_E^I (from the state theta), not R_b^I: d/dt [R]_i = S(e_z u3)[R]_i = -S([R]_i) e_z u3.
  4. psi of eq. (7) uses the end-effector position relative to the base's centre of rotation,
     in the base frame, arm mount offset included: (x_E, y_E) from p_base_ee(q) of the URDF.
  5. J_mm needs the base yaw, not among the paper's 19 states: it is CARRIED as a 20th state,
     integrated by eq. (1) (yaw_{k+1} = yaw_k + tau u3), so the state is 20 and the control 10.
  (1. the manipulability det(J J^T) of eq. 15e uses the 6x7 geometric Jacobian: see symbolic.py.)
Not corrected, measured: 6. an Euler step of theta leaves SO(3) (drift O(tau^2), see the tests).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from mmpc.errors import ModelError
from mmpc.model.pose import mat_from_vec9, vec9
from mmpc.model.robot import RobotModel
from mmpc.model.symbolic import SymbolicKinematics, skew_sx, symbolic_kinematics
from mmpc.model.variants import DEFAULT_VARIANT

__all__ = ["NX", "NU", "StateIndex", "ControlIndex", "PredictionState", "Control", "PredictionModel",
           "prediction_model", "state_from_measurement", "rot_z_sx"]

NX, NU = 20, 10


class StateIndex:
    """Slices of the 20-state (for bounds in an OCP); elsewhere use PredictionState."""
    p = slice(0, 3)
    theta = slice(3, 12)
    q = slice(12, 19)
    yaw = slice(19, 20)


class ControlIndex:
    """Slices of the 10-control; elsewhere use Control."""
    u = slice(0, 3)
    qdot = slice(3, 10)


def _is_casadi(v: Any) -> bool:
    return isinstance(v, (ca.SX, ca.MX, ca.DM))


def _cat(parts) -> Any:
    if any(_is_casadi(p) for p in parts):
        return ca.vertcat(*[ca.reshape(p, -1, 1) if _is_casadi(p) else ca.DM(np.reshape(p, (-1, 1))) for p in parts])
    return np.concatenate([np.reshape(np.asarray(p, dtype=float), -1) for p in parts])


@dataclass
class PredictionState:
    """Named view of the 20-state; works on numpy arrays and on CasADi SX/MX/DM vectors."""
    p_world_ee: Any          # (3,) m
    theta: Any               # (9,) f(R_world_ee): columns of R_world_ee stacked (eq. 4)
    q: Any                   # (7,) rad
    yaw_rad: Any             # scalar, base yaw

    def pack(self) -> Any:
        return _cat([self.p_world_ee, self.theta, self.q, self.yaw_rad])

    @classmethod
    def unpack(cls, x: Any) -> "PredictionState":
        if not _is_casadi(x):
            x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape[0] != NX:
            raise ModelError(f"prediction state: expected {NX} entries, got {x.shape[0]}")
        yaw = x[StateIndex.yaw][0] if not _is_casadi(x) else x[19]
        return cls(x[StateIndex.p], x[StateIndex.theta], x[StateIndex.q], yaw)

    @property
    def R_world_ee(self) -> Any:
        """theta as a 3x3 matrix (columns), numpy or CasADi; not projected onto SO(3)."""
        if _is_casadi(self.theta):
            return ca.reshape(self.theta, 3, 3)   # column-major: the inverse of f (eq. 4)
        return mat_from_vec9(self.theta)


@dataclass
class Control:
    """Named view of the 10-control: base twist u (forward m/s, left m/s, yaw rad/s) and qdot (rad/s)."""
    u: Any
    qdot: Any

    def pack(self) -> Any:
        return _cat([self.u, self.qdot])

    @classmethod
    def unpack(cls, w: Any) -> "Control":
        if not _is_casadi(w):
            w = np.asarray(w, dtype=float).reshape(-1)
        if w.shape[0] != NU:
            raise ModelError(f"control: expected {NU} entries, got {w.shape[0]}")
        return cls(w[ControlIndex.u], w[ControlIndex.qdot])


def rot_z_sx(yaw):
    c, s = ca.cos(yaw), ca.sin(yaw)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


class PredictionModel:
    """f_mm of eq. (11) as CasADi Functions (see the module docstring for the equations).

    Functions: ``J_mm_fn(x) -> 20x10``, ``f_cont_fn(x, w) -> x_dot = J_mm(x) w``,
    ``f_mm_fn(x, w, tau) -> x_next`` (one explicit Euler step, like the paper).
    """

    def __init__(self, kin: SymbolicKinematics):
        self.kin = kin
        x = ca.SX.sym("x", NX)
        w = ca.SX.sym("w", NU)
        tau = ca.SX.sym("tau_s")
        s = PredictionState.unpack(x)
        p_base_ee, R_base_ee = kin.fk_base_ee_fn(s.q)
        J_a = ca.jacobian(ca.vertcat(p_base_ee, ca.vec(R_base_ee)), s.q)  # 12x7, dT/dq, base frame
        R_b = rot_z_sx(s.yaw_rad)
        e_z = ca.DM([0, 0, 1])
        psi = R_b[0:2, 0:2] @ ca.vertcat(-p_base_ee[1], p_base_ee[0])          # eq. (7), mount-aware
        R = s.R_world_ee                                                       # R_E^I from the state
        Theta_3 = ca.vertcat(*[skew_sx(R[:, i]) @ e_z for i in range(3)])      # eq. (10), 9x1
        J_mm = ca.SX.zeros(NX, NU)
        J_mm[0:3, 0:2] = R_b[:, 0:2]                                           # base translation
        J_mm[0:2, 2] = psi                                                     # yaw moves the ee, eq. (7)
        J_mm[3:12, 2] = -Theta_3                                               # yaw turns the ee, eq. (10)
        J_mm[0:3, 3:10] = R_b @ J_a[0:3, :]                                    # correction 2
        for i in range(3):                                                     # correction 2, per column
            J_mm[3 + 3 * i:6 + 3 * i, 3:10] = R_b @ J_a[3 + 3 * i:6 + 3 * i, :]
        J_mm[12:19, 3:10] = ca.SX.eye(7)                                       # q_dot = qdot
        J_mm[19, 2] = 1                                                        # yaw_dot = u3 (correction 5)
        x_dot = J_mm @ w
        self.J_mm_fn = ca.Function("J_mm", [x], [J_mm], ["x"], ["J_mm"])
        self.f_cont_fn = ca.Function("f_cont", [x, w], [x_dot], ["x", "w"], ["x_dot"])
        self.f_mm_fn = ca.Function("f_mm", [x, w, tau], [x + tau * x_dot], ["x", "w", "tau_s"], ["x_next"])

    def predict(self, x, w, tau_s: float) -> np.ndarray:
        """Numeric one-step prediction (numpy in, numpy out)."""
        return np.array(self.f_mm_fn(np.asarray(x, float), np.asarray(w, float), tau_s)).reshape(-1)


@lru_cache(maxsize=None)
def prediction_model(variant: str = DEFAULT_VARIANT) -> PredictionModel:
    """One shared PredictionModel per variant."""
    return PredictionModel(symbolic_kinematics(variant))


def f_mm_fn(variant: str = DEFAULT_VARIANT) -> ca.Function:
    """The casadi.Function (x, w, tau_s) -> x_next of eq. (11) for ``variant``."""
    return prediction_model(variant).f_mm_fn


def state_from_measurement(base_pose, q, robot: RobotModel) -> np.ndarray:
    """The 20-state from a measured base pose (x_m, y_m, yaw_rad) and arm angles q (exact FK)."""
    p_world_ee, R_world_ee = robot.fk_world_ee(base_pose, q)
    return PredictionState(p_world_ee, vec9(R_world_ee), robot.check_q(q), float(np.asarray(base_pose, float)[2])).pack()
