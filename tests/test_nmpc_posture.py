"""The OCP's posture term w_q |q_k - q_ref|^2 (``posture_term``; the planner's posture recovery):
off (w_q = 0) the OCP's numbers are the paper's bit for bit, on it is one definition for both
backends and it pulls the plan toward q_ref."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mmpc.errors import ConfigError
from mmpc.model.prediction import StateIndex as XI
from mmpc.model.robot import RobotModel
from mmpc.model.scenarios import load_scenarios
from mmpc.nmpc import Nmpc, NmpcConfig, Status
from mmpc.nmpc.closed_loop import KinematicPlant
from mmpc.nmpc.ocp import NmpcOcp

LOCKSTEP = {"time_budget_s": None, "rti_iteration_budget_s": None}


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load("paper")


def _loop(robot, nmpc: Nmpc, scenario, steps: int) -> np.ndarray:
    """The commands of ``steps`` closed-loop periods on the kinematic plant, (steps, 10)."""
    plant = KinematicPlant(robot, scenario.initial_base_pose, scenario.initial_q)
    out = []
    for _ in range(steps):
        r = nmpc.solve(plant.measure(), (scenario.p_ref, scenario.R_ref))
        out.append(r.command.copy())
        plant.step(r.u, r.qdot, nmpc.config.tau_s)
    return np.array(out)


@pytest.mark.parametrize("backend", ["rti", "ipopt"])
def test_the_posture_term_at_zero_weight_leaves_the_closed_loop_bit_identical(robot, backend):
    """The default OCP carries the term with w_q = 0: 30 closed-loop periods of scenario 4 give
    exactly the commands of the OCP built without it (the paper's numbers are unchanged)."""
    sc = load_scenarios()[4]
    with_term = Nmpc(robot, NmpcConfig(backend=backend, posture_term=True, **LOCKSTEP))
    without = Nmpc(robot, NmpcConfig(backend=backend, posture_term=False, **LOCKSTEP))
    assert with_term.ocp.np == without.ocp.np + 9
    steps = 30 if backend == "rti" else 8
    np.testing.assert_array_equal(_loop(robot, with_term, sc, steps), _loop(robot, without, sc, steps))


def test_the_objective_adds_w_q_times_the_squared_joint_error_over_stages_1_to_N(robot):
    ocp = NmpcOcp(robot, NmpcConfig())
    w, p = ca.SX.sym("w", ocp.nw), ca.SX.sym("p", ocp.np)
    f = ca.Function("f", [w, p], [ocp.objective(w, p)])
    rng = np.random.default_rng(3)
    w0 = rng.normal(size=ocp.nw)
    sc = load_scenarios()[1]
    q_ref, w_q = rng.normal(size=7), 0.7
    base = float(f(w0, ocp.parameters(sc.p_ref, sc.R_ref)))
    on = float(f(w0, ocp.parameters(sc.p_ref, sc.R_ref, posture=(q_ref, w_q, 1.0))))
    X, U = ocp.unpack(w0)
    expected = w_q * sum(float(np.sum((X[k, XI.q] - q_ref) ** 2)) for k in range(1, ocp.N + 1))
    assert on - base == pytest.approx(expected, rel=1e-12)
    # the pose scale multiplies the pose terms of (13) only, not R's nor the slacks'
    R_part = float(np.sum(ocp.config.R_diag * U * U))
    slack = ocp.slacks(w0)
    s_part = float(np.sum(ocp.slack_penalties * slack) + 0.5 * ocp.config.slack_hessian * np.sum(slack * slack))
    zero_pose = float(f(w0, ocp.parameters(sc.p_ref, sc.R_ref, posture=(q_ref, w_q, 0.0))))
    assert zero_pose == pytest.approx(R_part + s_part + expected, rel=1e-10)
    half = float(f(w0, ocp.parameters(sc.p_ref, sc.R_ref, posture=(q_ref, w_q, 0.5))))
    assert half == pytest.approx(zero_pose + 0.5 * (base - R_part - s_part), rel=1e-10)


def test_both_backends_reach_the_same_optimum_with_the_posture_term_on(robot):
    """One definition for both: IPOPT and the SQP iterated to convergence agree with w_q > 0 (at the
    start of scenario 2: from the other starts the full-step SQP cycles, test_nmpc_solver.py)."""
    sc = load_scenarios()[2]
    m = KinematicPlant(robot, sc.initial_base_pose, sc.initial_q).measure()
    q_ref = np.asarray(sc.initial_q, float) + np.array([0.3, -0.2, 0.2, 0.1, -0.1, 0.2, 0.0])
    paper_S_p = {"S_p_collision": None}
    ipopt = Nmpc(robot, NmpcConfig(backend="ipopt", ipopt_tol=1e-12, max_iter=500, time_budget_s=None, **paper_S_p))
    sqp = Nmpc(robot, NmpcConfig(backend="rti", rti_iterations=300, rti_step_tol=1e-11, qp_tol=1e-12,
                                 rti_iteration_budget_s=None, time_budget_s=None, **paper_S_p))
    results = []
    for nmpc in (ipopt, sqp):
        nmpc.set_posture(q_ref, 5.0, 0.3)
        r = nmpc.solve(m, (sc.p_ref, sc.R_ref))
        assert r.status == Status.SOLVED and r.converged, r.status_text
        results.append(r)
    a, b = results
    assert abs(a.cost - b.cost) / abs(a.cost) < 1e-6
    np.testing.assert_allclose(a.command, b.command, atol=1e-5)


def test_the_posture_term_pulls_the_joints_toward_q_ref(robot):
    sc = load_scenarios()[4]
    m = KinematicPlant(robot, sc.initial_base_pose, sc.initial_q).measure()
    nmpc = Nmpc(robot, NmpcConfig(**LOCKSTEP))
    q0 = np.asarray(sc.initial_q, float)
    free = nmpc.solve(m, (sc.p_ref, sc.R_ref)).qdot[2]
    assert abs(free) > 0.1                      # the pose goal alone turns q3 ...
    q_ref = q0.copy()
    q_ref[2] -= 0.8 * np.sign(free)             # ... the posture asks the other way
    nmpc.reset()
    nmpc.set_posture(q_ref, 20.0)
    pulled = nmpc.solve(m, (sc.p_ref, sc.R_ref)).qdot[2]
    assert np.sign(free) * (free - pulled) > 0.1
    nmpc.set_posture(None)
    assert nmpc.posture is None


def test_set_posture_refuses_bad_values_and_an_ocp_without_the_term(robot):
    nmpc = Nmpc(robot, NmpcConfig(posture_term=False, **LOCKSTEP))
    with pytest.raises(ConfigError, match="posture_term"):
        nmpc.set_posture(np.zeros(7), 1.0)
    nmpc.set_posture(np.zeros(7), 0.0)      # off is always allowed
    on = Nmpc(robot, NmpcConfig(**LOCKSTEP))
    with pytest.raises(ConfigError, match="7 finite"):
        on.set_posture(np.zeros(6), 1.0)
    with pytest.raises(ConfigError, match="weight > 0"):
        on.set_posture(np.zeros(7), -1.0)
    with pytest.raises(ConfigError, match="pose scale"):
        on.set_posture(np.zeros(7), 1.0, -0.5)
