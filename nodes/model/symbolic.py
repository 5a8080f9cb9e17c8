"""Symbolic (CasADi SX) kinematics of the arm, built from the SAME pinocchio model as robot.py.

The PyPI ``pin`` wheel has no ``pinocchio.casadi``, so the chain is composed here: for each
joint of ``RobotModel.model`` (the arm, wheels locked) in order, ``oMi = oMi[parent] *
jointPlacements[i] * exp(axis q_i)``, then ``ee_link``'s frame placement. Joint kinds read
from the model: revolute about x, y, z or an unaligned axis. Nothing about the WAM is
written here: a different URDF gives a different chain.

    kin = SymbolicKinematics(robot)          # or symbolic_kinematics("paper"), cached
    p, R = kin.fk_base_ee_fn(q)              # casadi.Function q(7) -> p(3), R(3x3)
    J = kin.jacobian_base_fn(q)              # 6x7 geometric, rows (v, w), base_link axes
    m = kin.manipulability_fn(q)             # det(J J^T)

The Functions accept numbers (DM), SX or MX, so an OCP built with Opti or plain SX can call them.
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np
import pinocchio as pin

from mmpc.errors import ModelError
from mmpc.model.robot import EE_FRAME, RobotModel, cached_robot
from mmpc.model.variants import DEFAULT_VARIANT

__all__ = ["SymbolicKinematics", "symbolic_kinematics", "rot_axis_sx", "skew_sx"]


def skew_sx(v):
    """S(v) with S(v) x = v x x, for a CasADi 3-vector."""
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0))


def rot_axis_sx(axis: np.ndarray, angle):
    """Rotation by ``angle`` (symbolic) about the unit ``axis`` (numbers): Rodrigues' formula,
    written out for the coordinate axes so the expressions stay small."""
    c, s = ca.cos(angle), ca.sin(angle)
    ax = np.asarray(axis, dtype=float)
    if np.allclose(ax, [1, 0, 0]):
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if np.allclose(ax, [0, 1, 0]):
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    if np.allclose(ax, [0, 0, 1]):
        return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
    K = ca.DM(np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]]))
    return ca.DM.eye(3) + s * K + (1 - c) * (K @ K)


def _revolute_axis(joint: pin.JointModel) -> np.ndarray:
    kind = joint.shortname()
    fixed = {"JointModelRX": (1, 0, 0), "JointModelRY": (0, 1, 0), "JointModelRZ": (0, 0, 1)}
    if kind in fixed:
        return np.array(fixed[kind], dtype=float)
    if kind == "JointModelRevoluteUnaligned":
        return np.asarray(joint.extract().axis, dtype=float).reshape(3)
    raise ModelError(f"symbolic kinematics: joint kind {kind} is not supported (revolute joints only)")


class SymbolicKinematics:
    """CasADi SX forward kinematics and geometric Jacobian of ``robot.model`` (see module doc)."""

    def __init__(self, robot: RobotModel):
        model = robot.model
        self.robot = robot
        self.q = ca.SX.sym("q", model.nq)
        # joint placements in the model's root frame (= base_link)
        R_0 = [ca.SX.eye(3)] * model.njoints
        p_0 = [ca.SX.zeros(3)] * model.njoints
        axes_0, origins_0 = [], []
        for i in range(1, model.njoints):
            joint = model.joints[i]
            if joint.nq != 1:
                raise ModelError(f"symbolic kinematics: joint {model.names[i]} has nq={joint.nq}, expected 1")
            axis = _revolute_axis(joint)
            M = model.jointPlacements[i]
            parent = model.parents[i]
            R_joint = R_0[parent] @ ca.DM(M.rotation)              # joint frame before its motion
            p_0[i] = p_0[parent] + R_0[parent] @ ca.DM(M.translation)
            R_0[i] = R_joint @ rot_axis_sx(axis, self.q[joint.idx_q])
            axes_0.append((joint.idx_v, R_joint @ ca.DM(axis)))    # the axis is unchanged by its own motion
            origins_0.append(p_0[i])
        # every link frame of the arm in base_link: (p, R) as SX in q (for the collision spheres)
        self.link_poses_base: dict[str, tuple[ca.SX, ca.SX]] = {}
        for f in model.frames:
            if f.type == pin.FrameType.BODY:
                k = f.parentJoint
                self.link_poses_base[f.name] = (p_0[k] + R_0[k] @ ca.DM(f.placement.translation),
                                                R_0[k] @ ca.DM(f.placement.rotation))
        frame = model.frames[model.getFrameId(EE_FRAME)]
        j = frame.parentJoint
        self.R_base_ee = R_0[j] @ ca.DM(frame.placement.rotation)
        self.p_base_ee = p_0[j] + R_0[j] @ ca.DM(frame.placement.translation)
        # geometric Jacobian (rows v, w): column of revolute joint i = (z_i x (p_ee - o_i), z_i),
        # only joints on the ee's support path contribute
        support = set(model.supports[j])
        J = ca.SX.zeros(6, model.nv)
        for (idx_v, z_i), o_i, i in zip(axes_0, origins_0, range(1, model.njoints)):
            if i in support:
                J[0:3, idx_v] = ca.cross(z_i, self.p_base_ee - o_i)
                J[3:6, idx_v] = z_i
        self.J_base = J
        self.manipulability = ca.det(J @ J.T)
        self.fk_base_ee_fn = ca.Function("fk_base_ee", [self.q], [self.p_base_ee, self.R_base_ee],
                                         ["q"], ["p_base_ee", "R_base_ee"])
        self.jacobian_base_fn = ca.Function("jacobian_base", [self.q], [self.J_base], ["q"], ["J_base"])
        self.manipulability_fn = ca.Function("manipulability", [self.q], [self.manipulability], ["q"], ["det_JJt"])


@lru_cache(maxsize=None)
def symbolic_kinematics(variant: str = DEFAULT_VARIANT) -> SymbolicKinematics:
    """One shared SymbolicKinematics per variant, built from ``cached_robot(variant)``."""
    return SymbolicKinematics(cached_robot(variant))
