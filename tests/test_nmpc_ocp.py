"""The OCP of eq. (15): its pieces against independent computations (numpy, pinocchio, finite
differences), the compiled stage functions against the symbolic ones, and the box margin
against the Euler model's measured one-step error."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mmpc.errors import ConfigError
from mmpc.model.pose import rot_zyx, vec9
from mmpc.model.prediction import NX, prediction_model, state_from_measurement
from mmpc.model.robot import RobotModel
from mmpc.nmpc import NmpcConfig
from mmpc.nmpc.backends import RtiBackend
from mmpc.nmpc.closed_loop import integrate_base_pose
from mmpc.nmpc.ocp import NmpcOcp, ldl_pivots


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load("paper")


#: The OCP before issues 13 and 18: hard rows, det(J J^T), no collision rows (what these tests
#: pin down exactly; the soft and collision rows have their own tests below).
PAPER_OCP = dict(soft_constraints=False, collision_avoidance=False, singularity_form="det")


@pytest.fixture(scope="module")
def ocp(robot):
    return NmpcOcp(robot, NmpcConfig(**PAPER_OCP))


def random_w(ocp, rng):
    """A random point of the NLP: states from random configurations, controls inside U."""
    X = np.zeros((ocp.N + 1, NX))
    for k in range(ocp.N + 1):
        q = rng.uniform(ocp.q_lower, ocp.q_upper)
        X[k] = state_from_measurement(np.r_[rng.uniform(-2, 2, 2), rng.uniform(-3, 3)], q, ocp.robot)
    U = np.hstack([rng.uniform(-0.05, 0.05, (ocp.N, 3)), rng.uniform(-0.5, 0.5, (ocp.N, 7))])
    return ocp.pack(X, U)


def test_singularity_function_is_det_JJt(robot, ocp):
    """The LDL form of det(J J^T) equals numpy's det of pinocchio's 6x7 Jacobian (eq. 15e corrected)."""
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.uniform(ocp.q_lower, ocp.q_upper)
        J = robot.jacobian_base(q)
        expected = np.linalg.det(J @ J.T)
        assert float(ocp.sx.singularity(q)) == pytest.approx(expected, rel=1e-9, abs=1e-15)
    A = rng.normal(size=(6, 9))
    A = A @ A.T
    assert np.prod([float(d) for d in ldl_pivots(ca.DM(A))]) == pytest.approx(np.linalg.det(A), rel=1e-10)


def test_objective_equals_eq16(ocp):
    """f(w; p) against eq. (13) with eq. (14) written out in numpy."""
    rng = np.random.default_rng(2)
    w = random_w(ocp, rng)
    p_ref, R_ref = np.array([0.1, -0.2, 0.5]), rot_zyx(0.3, -1.1, 2.0)
    p = ocp.parameters(p_ref, R_ref)
    X, U = ocp.unpack(w)
    cfg = ocp.config

    def stage(x, Wp, Wth):
        e_p = x[0:3] - p_ref
        R = x[3:12].reshape(3, 3, order="F")
        e_th = vec9(np.eye(3)) - vec9(R.T @ R_ref)
        return e_p @ (Wp * e_p) + e_th @ (Wth * e_th)

    expected = sum(stage(X[k], cfg.Q_p_diag, cfg.Q_theta_diag) + U[k] @ (cfg.R_diag * U[k]) for k in range(ocp.N))
    expected += stage(X[ocp.N], cfg.S_p_diag, cfg.S_theta_diag)
    ws, ps = ca.SX.sym("w", ocp.nw), ca.SX.sym("p", ocp.np)
    f = ca.Function("f", [ws, ps], [ocp.objective(ws, ps)])
    assert float(f(w, p)) == pytest.approx(expected, rel=1e-12)


def test_constraints_in_stage_order_with_the_model(ocp):
    """g(w): dynamics defects x_{k+1} - f_mm, wheel speeds H u, det on stages 1..N, in hpipm's order."""
    rng = np.random.default_rng(3)
    w = random_w(ocp, rng)
    nlp = ocp.nlp_sx()
    g = np.asarray(ca.Function("g", [nlp["x"], nlp["p"]], [nlp["g"]])(w, np.zeros(ocp.np))).ravel()
    X, U = ocp.unpack(w)
    f_mm = prediction_model("paper").f_mm_fn
    expected, lb = [], []
    for k in range(ocp.N):
        expected.append(np.asarray(f_mm(X[k], U[k], ocp.config.tau_s)).ravel() - X[k + 1])
        lb.append(np.zeros(NX))
        expected.append(ocp.H @ U[k][0:3])
        lb.append(np.full(4, -ocp.omega_max_rad_s))
        M = ocp.config.singularity_substeps                 # (15e) between the stages
        for j in range(1, M):
            expected.append([ocp.robot.manipulability(X[k][12:19] + j / M * ocp.config.tau_s * U[k][3:10])])
            lb.append([ocp.config.singularity_margin_factor * ocp.config.eps_manipulability])
        if k >= 1:
            expected.append([ocp.robot.manipulability(X[k][12:19])])
            lb.append([ocp.config.singularity_margin_factor * ocp.config.eps_manipulability])
    expected.append([ocp.robot.manipulability(X[ocp.N][12:19])])
    lb.append([ocp.config.singularity_margin_factor * ocp.config.eps_manipulability])
    np.testing.assert_allclose(g, np.concatenate(expected), rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(nlp["lbg"], np.concatenate(lb))
    assert len(g) == sum(NX for _ in range(ocp.N)) + sum(ocp.ng_stage)


def test_variable_bounds(ocp):
    """(15c) joint limits and the backed-off box on stages 1..N, (15d) joint speeds, x_0 free until set."""
    cfg = ocp.config
    x0, x1, u0 = ocp.x_slice(0), ocp.x_slice(1), ocp.u_slice(0)
    assert np.all(np.isinf(ocp.lbw[x0]))
    np.testing.assert_array_equal(ocp.lbw[x1][12:19], ocp.q_lower)
    np.testing.assert_array_equal(ocp.ubw[x1][12:19], ocp.q_upper)
    # ... the URDF's limits backed off from the stops (NmpcConfig.joint_limit_margin_rad)
    assert cfg.joint_limit_margin_rad == 0.002
    np.testing.assert_allclose(ocp.q_lower, np.asarray(ocp.robot.q_lower) + 0.002, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ocp.q_upper, np.asarray(ocp.robot.q_upper) - 0.002, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ocp.ubw[x1][0:3], np.asarray(cfg.ee_box_upper_m) - np.asarray(cfg.ee_box_margin_m))
    np.testing.assert_allclose(ocp.lbw[x1][0:3], np.asarray(cfg.ee_box_lower_m) + np.asarray(cfg.ee_box_margin_m)
                               + [0.0, 0.0, cfg.ee_box_floor_margin_m])
    np.testing.assert_array_equal(ocp.ubw[u0][3:10], ocp.qdot_max_rad_s)
    assert np.all(np.isinf(ocp.ubw[u0][0:3])) and np.all(np.isinf(ocp.ubw[x1][3:12]))
    lbw, ubw = ocp.lbw.copy(), ocp.ubw.copy()
    x_hat = np.arange(NX, dtype=float)
    ocp.set_initial_state(lbw, ubw, x_hat)
    np.testing.assert_array_equal(lbw[x0], x_hat)
    np.testing.assert_array_equal(ubw[x0], x_hat)


def test_compiled_linearisation_equals_symbolic(robot, ocp):
    """The real-time iteration's g and dg/dw (MX over compiled C) equal the SX NLP's: one NLP."""
    rti = RtiBackend(ocp, ocp.config)
    nlp = ocp.nlp_sx()
    sx = ca.Function("sx", [nlp["x"], nlp["p"]], [nlp["g"], ca.jacobian(nlp["g"], nlp["x"])])
    rng = np.random.default_rng(4)
    p = np.zeros(ocp.np)
    for _ in range(3):
        w = random_w(ocp, rng)
        g_c, J_c = rti._lin(w, p)
        g_s, J_s = sx(w, p)
        assert J_c.sparsity() == J_s.sparsity()
        np.testing.assert_allclose(g_c.full(), g_s.full(), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(J_c.full(), J_s.full(), rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(rti.lbg, nlp["lbg"])
    np.testing.assert_array_equal(rti.ubg, nlp["ubg"])


def test_singularity_gradient_finite_differences(ocp):
    q = np.array([0.3, -0.7, 0.4, 1.2, -0.5, 0.6, 0.2])
    qs = ca.SX.sym("q", 7)
    grad = ca.Function("g", [qs], [ca.gradient(ocp.sx.singularity(qs), qs)])
    h = 1e-6
    fd = [(float(ocp.sx.singularity(q + h * e)) - float(ocp.sx.singularity(q - h * e))) / (2 * h) for e in np.eye(7)]
    np.testing.assert_allclose(np.asarray(grad(q)).ravel(), fd, rtol=1e-5, atol=1e-10)


def test_box_margin_bounds_the_euler_error(robot, ocp):
    """The backed-off box is safe: over random configurations and controls at the limits of U,
    the one-step Euler prediction of p_world_ee is within ee_box_margin_m of the exact motion."""
    rng = np.random.default_rng(5)
    f = prediction_model("paper")
    margin = np.asarray(ocp.config.ee_box_margin_m)
    worst = np.zeros(3)
    tau = ocp.config.tau_s
    for i in range(3000):
        q = rng.uniform(ocp.q_lower, ocp.q_upper)
        pose = np.r_[rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi)]
        qdot = rng.choice([-1.0, 1.0], 7) * ocp.qdot_max_rad_s
        d = rng.normal(size=3)
        u = d / np.max(np.abs(ocp.H @ d)) * ocp.omega_max_rad_s * rng.uniform(0, 1)
        x1 = f.predict(state_from_measurement(pose, q, robot), np.r_[u, qdot], tau)
        p1, _ = robot.fk_world_ee(integrate_base_pose(pose, u, tau), q + tau * qdot)
        worst = np.maximum(worst, np.abs(x1[0:3] - p1))
    print(f"\nworst one-step Euler error of p_world_ee at the limits of U (m): {worst}")
    assert np.all(worst <= margin)
    assert worst[2] > 0.5 * margin[2]   # the margin is not needlessly wide


def test_config_defaults_are_the_paper_and_validated():
    cfg = NmpcConfig()
    assert (cfg.tau_s, cfg.horizon) == (0.15, 5)
    np.testing.assert_array_equal(cfg.Q_p_diag, [2, 2, 2])
    np.testing.assert_array_equal(cfg.S_theta_diag, np.full(9, 15.0))
    np.testing.assert_array_equal(cfg.R_diag, np.ones(10))
    assert cfg.ee_box_upper_m == (3.0, 3.0, 1.43) and cfg.ee_box_lower_m == (-3.0, -3.0, 0.4)
    assert cfg.eps_manipulability == 1e-6 and cfg.singularity_threshold == 2e-6  # the OCP's, with its margin
    assert NmpcConfig(Q_p=(1.0, 2.0, 3.0)).Q_p_diag.tolist() == [1.0, 2.0, 3.0]
    # S_p_collision: the terminal weight while the collision rows are on (50, the default; None: S_p)
    assert cfg.S_p_collision == 50.0 and cfg.collision_avoidance and cfg.S_p_diag.tolist() == [50.0] * 3
    assert NmpcConfig(S_p_collision=None).S_p_diag.tolist() == [2.0] * 3
    assert NmpcConfig(collision_avoidance=False).S_p_diag.tolist() == [2.0] * 3
    assert NmpcConfig(S_p_collision=50.0).S_p_diag.tolist() == [50.0] * 3
    assert NmpcConfig(S_p_collision=50.0, collision_avoidance=False).S_p_diag.tolist() == [2.0] * 3
    assert NmpcConfig(S_p=(1.0, 2.0, 3.0), S_p_collision=50.0, collision_avoidance=False).S_p_diag.tolist() == [1.0, 2.0, 3.0]
    for bad in ({"horizon": 0}, {"tau_s": -1.0}, {"R": 0.0}, {"Q_p": (1.0, 2.0)}, {"backend": "fatrop"},
                {"ee_box_margin_m": (4.0, 0.0, 0.0)}, {"time_budget_s": 0.0}, {"singularity_margin_factor": 0.5},
                {"ee_box_floor_margin_m": -0.01}, {"ee_box_floor_margin_m": 1.1}, {"S_p": -1.0}, {"S_p_collision": (1.0, 2.0)},
                {"joint_limit_margin_rad": -0.001}):
        with pytest.raises(ConfigError):
            NmpcConfig(**bad)
    with pytest.raises(ConfigError):
        cfg.with_(horizon_steps=3)


def test_config_loads_from_a_file_mapping():
    from mmpc.config import from_dict

    cfg = from_dict(NmpcConfig, {"Q_p": [1, 2, 3], "backend": "ipopt", "time_budget_s": None, "horizon": 10},
                    source="planner.yaml")
    assert cfg.Q_p_diag.tolist() == [1.0, 2.0, 3.0] and cfg.backend == "ipopt" and cfg.time_budget_s is None
    with pytest.raises(ConfigError, match="horizn"):
        from_dict(NmpcConfig, {"horizn": 3}, source="planner.yaml")
