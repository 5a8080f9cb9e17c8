"""Symbolic (CasADi) kinematics against pinocchio, and both Jacobians against finite differences."""
import casadi as ca
import numpy as np
import pytest

from mmpc.model.robot import RobotModel, cached_robot
from mmpc.model.symbolic import symbolic_kinematics
from mmpc.model.variants import VARIANTS

RNG = np.random.default_rng(11)


def vee(S):
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2


def fd_geometric_jacobian(fk, q, h=1e-6):
    """Central differences: linear rows from p, angular rows from vee(dR/dq R^T)."""
    J = np.zeros((6, 7))
    _, R0 = fk(q)
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        p_plus, R_plus = fk(q + dq)
        p_minus, R_minus = fk(q - dq)
        J[:3, i] = (p_plus - p_minus) / (2 * h)
        J[3:, i] = vee((R_plus - R_minus) / (2 * h) @ R0.T)
    return J


@pytest.mark.parametrize("variant", VARIANTS)
def test_symbolic_equals_numeric(variant):
    robot, kin = cached_robot(variant), symbolic_kinematics(variant)
    worst = 0.0
    for q in RNG.uniform(robot.q_lower, robot.q_upper, size=(100, 7)):
        p, R = kin.fk_base_ee_fn(q)
        p_n, R_n = robot.fk_base_ee(q)
        J, m = np.array(kin.jacobian_base_fn(q)), float(kin.manipulability_fn(q))
        worst = max(worst, np.abs(np.array(p).ravel() - p_n).max(), np.abs(np.array(R) - R_n).max(),
                    np.abs(J - robot.jacobian_base(q)).max(), abs(m - robot.manipulability(q)))
    assert worst < 1e-12, worst


@pytest.mark.parametrize("variant", VARIANTS)
def test_jacobians_match_central_differences(variant):
    robot, kin = cached_robot(variant), symbolic_kinematics(variant)

    def fk_sym(q):
        p, R = kin.fk_base_ee_fn(q)
        return np.array(p).ravel(), np.array(R)

    for q in RNG.uniform(robot.q_lower, robot.q_upper, size=(20, 7)):
        J_fd = fd_geometric_jacobian(fk_sym, q)
        assert np.abs(np.array(kin.jacobian_base_fn(q)) - J_fd).max() < 1e-6
        assert np.abs(robot.jacobian_base(q) - fd_geometric_jacobian(robot.fk_base_ee, q)).max() < 1e-6


def test_symbolic_linear_jacobian_is_the_derivative_of_the_symbolic_position():
    kin = symbolic_kinematics("paper")
    J_auto = ca.Function("J", [kin.q], [ca.jacobian(kin.p_base_ee, kin.q)])
    for q in RNG.uniform(-1, 1, size=(10, 7)):
        assert np.abs(np.array(J_auto(q)) - np.array(kin.jacobian_base_fn(q))[:3]).max() < 1e-12


def test_symbolic_follows_the_urdf_it_is_given(tmp_path):
    """One URDF feeds both: change the mount in the file and the symbolic chain moves with it."""
    robot = RobotModel.load("paper")
    text = robot.urdf_text.replace('<origin xyz="0.139 0 0.036" rpy="0 0 0" />',
                                   '<origin xyz="0.5 0.25 0.1" rpy="0 0 0" />')
    assert text != robot.urdf_text
    moved = RobotModel.from_urdf_text(text)
    from mmpc.model.symbolic import SymbolicKinematics
    q = RNG.uniform(-1, 1, 7)
    p, _ = SymbolicKinematics(moved).fk_base_ee_fn(q)
    assert np.allclose(np.array(p).ravel() - robot.fk_base_ee(q)[0], [0.5 - 0.139, 0.25, 0.1 - 0.036], atol=1e-12)


def test_functions_accept_mx():
    kin = symbolic_kinematics("paper")
    q = ca.MX.sym("q", 7)
    f = ca.Function("f", [q], [kin.manipulability_fn(q)])
    q0 = np.array([0, -0.17, 0, 0.46, 0, -0.28, 0])
    assert abs(float(f(q0)) - cached_robot("paper").manipulability(q0)) < 1e-15
