"""One reference a stage in the OCP (issue 17): a set point is the same pose at every stage and gives
what it gave before, both backends agree on a moving reference, and a moving reference is tracked
in an in-process loop, better with the preview than with the moving point."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mmpc.model.pose import orientation_error_metric, rot_z, rot_zyx, vec9
from mmpc.model.robot import RobotModel
from mmpc.model.scenarios import load_scenarios
from mmpc.model.trajectory import Trajectory
from mmpc.nmpc import Nmpc, NmpcConfig, Status
from mmpc.nmpc.closed_loop import KinematicPlant
from mmpc.nmpc.controller import Preview
from mmpc.nmpc.ocp import NP_REF, NmpcOcp

PAPER_OCP = dict(soft_constraints=False, collision_avoidance=False, singularity_form="det")
Q0 = [0.0, 0.6, 0.0, 1.9, 0.0, np.pi - 2.5, 0.0]      # the shipped tracking files' start: tool down at [0.70, 0, 0.66]


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load("paper")


def circle(period_s=20.0, repeat=2) -> Trajectory:
    """The shape of launch_configs/track_circle.yaml: 0.3 m round the point 0.3 m ahead of the start."""
    t = np.linspace(0.0, period_s, 25)
    a = 2 * np.pi * t / period_s
    P = np.c_[1.0023 - 0.3 * np.cos(a), -0.3 * np.sin(a), np.full(a.size, 0.6632)]
    P[-1] = P[0]
    return Trajectory(t, P, [rot_zyx(0.0, np.pi, 0.0)] * t.size, repeat=repeat)


def stages(p, R, n):
    return np.tile(p, (n, 1)), np.tile(R, (n, 1, 1))


def test_parameters_one_reference_a_stage(robot):
    ocp = NmpcOcp(robot, NmpcConfig(**PAPER_OCP))
    n = ocp.N + 1
    p, R = np.array([0.1, -0.2, 0.5]), rot_zyx(0.3, -1.1, 2.0)
    assert ocp.np_ref == NP_REF * n
    np.testing.assert_array_equal(ocp.parameters(p, R), ocp.parameters(*stages(p, R, n)))  # a set point = every stage
    P = np.arange(3 * n, dtype=float).reshape(n, 3)
    Rs = np.array([rot_z(0.1 * k) for k in range(n)])
    par = ocp.parameters(P, Rs)[:ocp.np_ref].reshape(n, NP_REF)   # then the posture term's (NP_POSTURE)
    for k in range(n):                                          # r_k = [p_k, f(R_k)] (eq. 4)
        np.testing.assert_array_equal(par[k], np.r_[P[k], vec9(Rs[k])])


def test_objective_weighs_each_stage_against_its_own_reference(robot):
    """f(w; p) against eq. (13) written out in numpy with r_k at stage k."""
    ocp = NmpcOcp(robot, NmpcConfig(**PAPER_OCP))
    cfg, N = ocp.config, ocp.N
    rng = np.random.default_rng(7)
    X = np.zeros((N + 1, 20))
    for k in range(N + 1):
        q = rng.uniform(ocp.q_lower, ocp.q_upper)
        base = np.r_[rng.uniform(-1, 1, 2), rng.uniform(-3, 3)]
        pk, Rk = robot.fk_world_ee(base, q)
        X[k] = np.r_[pk, vec9(Rk), q, base[2]]
    U = rng.uniform(-0.05, 0.05, (N, 10))
    w = ocp.pack(X, U)
    P = rng.uniform(-1, 1, (N + 1, 3))
    Rs = np.array([rot_zyx(*rng.uniform(-3, 3, 3)) for _ in range(N + 1)])

    def stage(x, k, Wp, Wth):
        e_p = x[0:3] - P[k]
        e_th = vec9(np.eye(3)) - vec9(x[3:12].reshape(3, 3, order="F").T @ Rs[k])
        return e_p @ (Wp * e_p) + e_th @ (Wth * e_th)

    expected = sum(stage(X[k], k, cfg.Q_p_diag, cfg.Q_theta_diag) + U[k] @ (cfg.R_diag * U[k]) for k in range(N))
    expected += stage(X[N], N, cfg.S_p_diag, cfg.S_theta_diag)
    ws, ps = ca.SX.sym("w", ocp.nw), ca.SX.sym("p", ocp.np)
    f = ca.Function("f", [ws, ps], [ocp.objective(ws, ps)])
    assert float(f(w, ocp.parameters(P, Rs))) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("backend", ["rti", "ipopt"])
def test_a_set_point_given_as_a_preview_solves_exactly_as_before(robot, backend):
    """The same pose at every stage: the same command, bit for bit, as the (p, R) set point."""
    nmpc = Nmpc(robot, NmpcConfig(backend=backend, time_budget_s=None, rti_iteration_budget_s=None))
    s = load_scenarios()[3]
    m = KinematicPlant(robot, s.initial_base_pose, s.initial_q).measure()
    a = nmpc.solve(m, (s.p_ref, s.R_ref))
    nmpc.reset()
    b = nmpc.solve(m, Preview(*stages(s.p_ref, s.R_ref, nmpc.N + 1)))
    assert a.status == b.status == Status.SOLVED
    np.testing.assert_array_equal(a.command, b.command)
    assert a.cost == b.cost


def test_both_backends_agree_on_a_moving_reference(robot):
    """IPOPT and the SQP iterated to convergence reach the same optimum with a circle's preview
    (the paper's terminal weight: with S_p_collision = 50 both converge, to two local optima whose
    costs differ by 1e-3 relative at t = 0, measured)."""
    ipopt = Nmpc(robot, NmpcConfig(backend="ipopt", ipopt_tol=1e-12, max_iter=500, time_budget_s=None, R=0.01,
                                   S_p_collision=None))
    sqp = Nmpc(robot, NmpcConfig(backend="rti", rti_iterations=300, rti_step_tol=1e-11, rti_step_stages=None, qp_tol=1e-12,
                                 rti_iteration_budget_s=None, time_budget_s=None, R=0.01, S_p_collision=None))
    traj = circle()
    m = KinematicPlant(robot, [0.0, 0.0, 0.0], Q0).measure()
    for t in (0.0, 3.0):
        ref = Preview(*traj.preview(t, 0.15, ipopt.N))
        a, b = ipopt.solve(m, ref), sqp.solve(m, ref)
        assert a.converged and b.converged, (a.status_text, b.status_text)
        assert abs(a.cost - b.cost) / abs(a.cost) < 1e-6
        np.testing.assert_allclose(a.command, b.command, atol=1e-5)
        ipopt.reset()
        sqp.reset()


def track(robot, nmpc: Nmpc, traj: Trajectory, preview: bool) -> tuple[np.ndarray, np.ndarray]:
    """In-process loop (exact kinematics): position errors and E^theta against r(t_k) after the first pass."""
    plant = KinematicPlant(robot, [0.0, 0.0, 0.0], Q0)
    tau, N = nmpc.config.tau_s, nmpc.N
    e_p, e_th = [], []
    nmpc.reset()
    for k in range(int(round(traj.duration_s / tau))):
        t = k * tau
        m = plant.measure()
        if preview:
            ref = Preview(*traj.preview(t, tau, N))
        else:
            ref = Preview(*stages(*traj.pose(t), N + 1))
        r = nmpc.solve(m, ref)
        assert r.fallback == "none", r.status_text
        if t >= traj.period_s:
            p_r, R_r = traj.pose(t)
            e_p.append(np.linalg.norm(m.p_world_ee - p_r))
            e_th.append(orientation_error_metric(m.R_world_ee, R_r))
        plant.step(r.u, r.qdot, tau)
    return np.array(e_p), np.array(e_th)


@pytest.mark.slow
def test_a_moving_reference_is_tracked_and_the_preview_is_better(robot):
    """The circle of track_circle.yaml (0.094 m/s, the base driving): with the preview within a few mm on
    the second turn; with the moving point r(t_k) at every stage it trails by centimetres (measured
    1.0 mm and 22 mm RMS, README "Trajectory tracking")."""
    nmpc = Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None, R=0.01))
    traj = circle(period_s=20.0, repeat=2)
    with_preview, _ = track(robot, nmpc, traj, preview=True)
    moving_point, _ = track(robot, nmpc, traj, preview=False)
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))  # noqa: E731
    print(f"\nsecond turn: preview RMS {rms(with_preview) * 1e3:.2f} mm, max {with_preview.max() * 1e3:.2f} mm; "
          f"moving point RMS {rms(moving_point) * 1e3:.2f} mm, max {moving_point.max() * 1e3:.2f} mm")
    assert rms(with_preview) < 3e-3 and with_preview.max() < 5e-3
    assert rms(moving_point) > 5 * rms(with_preview)
