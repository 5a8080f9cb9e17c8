"""The soft QP (issue 18) and the collision rows (issue 13): the rows against finite differences
and the numeric model, the margin against the measured one-step error, the broad phase, a QP
that stays feasible where the hard one is not, and closed loops checked for contacts by PyBullet."""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from mmpc.errors import ConfigError
from mmpc.model.obstacles import MAX_OBSTACLES, Obstacle, signed_distance
from mmpc.model.pose import rot_z
from mmpc.model.prediction import prediction_model, state_from_measurement
from mmpc.model.robot import RobotModel
from mmpc.model.scenarios import load_scenarios
from mmpc.nmpc import MeasuredState, Nmpc, NmpcConfig, Status
from mmpc.nmpc.closed_loop import KinematicPlant, run_scenario
from mmpc.nmpc.collision_rows import CM_PER_M, OBSTACLE_PARAMS, obstacle_parameters
from mmpc.nmpc.controller import integrate_base_pose
from mmpc.nmpc.ocp import NmpcOcp

NO_BUDGET = dict(time_budget_s=None, rti_iteration_budget_s=None)


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load("paper")


@pytest.fixture(scope="module")
def ocp(robot):
    return NmpcOcp(robot, NmpcConfig())


def random_state(ocp, rng):
    q = rng.uniform(np.asarray(ocp.robot.q_lower), np.asarray(ocp.robot.q_upper))  # the URDF's joint space
    pose = np.r_[rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi)]
    return pose, q, state_from_measurement(pose, q, ocp.robot)


def fd_jacobian(f, x, h=1e-6):
    return np.column_stack([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)])


def test_new_rows_jacobians_against_finite_differences(ocp):
    """The selected self rows, the obstacle rows (all three kinds and a footprint row) and the soft
    (15e) row: their symbolic Jacobians equal central differences."""
    col = ocp.collision
    rng = np.random.default_rng(11)
    obstacles = (Obstacle("table", "box", (0.9, 0.2, 0.6), (0.6, 0.8, 0.05), 0.4),
                 Obstacle("ball", "sphere", (0.4, -0.5, 1.0), (0.2,)),
                 Obstacle("pillar", "cylinder", (-0.3, 0.8, 0.5), (0.1, 1.0)))
    pose, q, x = random_state(ocp, rng)
    params = col.select(np.tile(x, (3, 1)), obstacles)
    S_self, P_world = params[: col.k_self * col.n_self], params[col.k_self * col.n_self:]
    assert np.count_nonzero(P_world) > 0
    qs, xs = ca.SX.sym("q", 7), ca.SX.sym("x", 20)
    J_self = ca.Function("j", [qs], [ca.jacobian(col.self_sel_fn(qs, S_self), qs)])
    J_world = ca.Function("j", [xs], [ca.jacobian(col.world_sel_fn(xs, P_world), xs)])
    J_sing = ca.Function("j", [qs], [ca.jacobian(ocp.sx.singularity(qs), qs)])
    for _ in range(3):
        _, q, x = random_state(ocp, rng)
        np.testing.assert_allclose(np.asarray(J_self(q)), fd_jacobian(lambda v: np.asarray(col.self_sel_fn(v, S_self)).ravel(), q),
                                   rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(J_world(x)), fd_jacobian(lambda v: np.asarray(col.world_sel_fn(v, P_world)).ravel(), x),
                                   rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(J_sing(q)), fd_jacobian(lambda v: np.asarray(ocp.sx.singularity(v)).ravel(), q),
                                   rtol=1e-5, atol=1e-6)


def test_sphere_world_centres_from_the_state_equal_the_numeric_model(robot, ocp):
    """p_world_base = p_world_ee - Rz(yaw) p_base_ee(q), then the spheres: against pinocchio's link
    poses placed at the base pose; and each obstacle row is 100 (sd - r - margin) of the numeric
    signed distance."""
    col, cm = ocp.collision, ocp.collision.collision
    rng = np.random.default_rng(12)
    ob = Obstacle("ball", "sphere", (0.4, -0.5, 1.0), (0.2,))
    for _ in range(10):
        pose, q, x = random_state(ocp, rng)
        exact = np.r_[pose[0:2], robot.base_height_m] + (rot_z(pose[2]) @ cm.sphere_centers_base(q).T).T
        np.testing.assert_allclose(col.sphere_centers_world(x), exact, atol=1e-12)
        np.testing.assert_allclose(col.p_world_base(x), np.r_[pose[0:2], robot.base_height_m], atol=1e-12)
        sph, _ = col.world_clearances(x, (ob,))
        np.testing.assert_allclose(sph[0], [signed_distance(ob, c) for c in exact] - cm.sphere_radii_m, atol=1e-9)


def test_collision_margin_bounds_the_one_step_error_of_the_spheres(robot, ocp):
    """Over random states and controls at the limits of U, the spheres' world centres predicted by
    the Euler model are within collision_margin_m of the exact motion (README: 12.5 mm measured
    over 2000 samples), and the self rows dip less than it between their samples."""
    col, cm = ocp.collision, ocp.collision.collision
    f = prediction_model("paper")
    rng = np.random.default_rng(13)
    tau, margin, self_margin = ocp.config.tau_s, ocp.config.collision_margin_m, ocp.config.collision_self_margin_m
    worst, worst_dip = 0.0, 0.0
    for i in range(400):
        pose, q, x0 = random_state(ocp, rng)
        qdot = rng.choice([-1.0, 1.0], 7) * ocp.qdot_max_rad_s
        d = rng.normal(size=3)
        u = d / np.max(np.abs(ocp.H @ d)) * ocp.omega_max_rad_s * rng.uniform(0, 1)
        x1 = f.predict(x0, np.r_[u, qdot], tau)
        b1 = integrate_base_pose(pose, u, tau)
        exact = np.r_[b1[0:2], robot.base_height_m] + (rot_z(b1[2]) @ cm.sphere_centers_base(q + tau * qdot).T).T
        worst = max(worst, float(np.max(np.linalg.norm(col.sphere_centers_world(x1) - exact, axis=1))))
        if i < 100:
            fine = col.self_clearances([q + a * tau * qdot for a in np.linspace(0, 1, 13)])
            Mc = ocp.config.collision_substeps
            samples = fine[:: 12 // Mc]
            worst_dip = max(worst_dip, float(np.max(samples.min(0) - fine.min(0))) / CM_PER_M)
    print(f"\nworst one-step error of the sphere centres {worst * 1e3:.1f} mm, self-row dip {worst_dip * 1e3:.1f} mm")
    assert worst <= margin and worst_dip <= self_margin
    assert worst > 0.5 * margin


def test_broad_phase_picks_the_nearest_rows(ocp):
    col = ocp.collision
    rng = np.random.default_rng(14)
    _, q, x = random_state(ocp, rng)
    ob = Obstacle("ball", "sphere", tuple(col.sphere_centers_world(x)[-1] + [0.3, 0.0, 0.0]), (0.1,))
    params = col.select(np.tile(x, (3, 1)), (ob,))
    S = params[: col.k_self * col.n_self].reshape(col.k_self, col.n_self, order="F")
    clear = col.self_clearances([q])[0]
    chosen = np.flatnonzero(S.sum(0))
    assert len(chosen) == col.k_self and set(np.argsort(clear)[: col.k_self]) == set(chosen)
    rows = np.asarray(col.world_sel_fn(x, params[col.k_self * col.n_self:])).ravel()
    sph, _ = col.world_clearances(x, (ob,))
    assert rows[0] == pytest.approx(CM_PER_M * (sph.min() - col.margin_m), abs=1e-6)   # the nearest sphere first


def test_obstacle_slots_are_validated():
    with pytest.raises(ConfigError):
        obstacle_parameters([Obstacle(f"o{i}", "sphere", (5.0, 5.0, 1.0), (0.1,)) for i in range(MAX_OBSTACLES + 1)])
    P, used = obstacle_parameters([Obstacle("b", "box", (1.0, 2.0, 0.5), (0.2, 0.3, 0.4), 0.1)])
    assert used.tolist() == [True] + [False] * (MAX_OBSTACLES - 1) and P.size == MAX_OBSTACLES * OBSTACLE_PARAMS


def low_tool_state(robot, scenario) -> MeasuredState:
    """The tool 12 cm under the end-effector box's floor (z 0.28 m): no period can bring it back
    above the OCP's floor (0.42 m), so the hard rows' first linearisation is infeasible."""
    q = np.array(scenario.initial_q, float)
    lo, hi = 0.0, 1.9
    for _ in range(60):                                       # bisect the shoulder pitch for z = 0.28 m
        q[1] = 0.5 * (lo + hi)
        z = robot.fk_world_ee(scenario.initial_base_pose, q)[0][2]
        lo, hi = (q[1], hi) if z > 0.28 else (lo, q[1])
    return KinematicPlant(robot, scenario.initial_base_pose, q).measure()


def test_soft_qp_returns_a_step_where_the_hard_one_is_infeasible(robot):
    """Hard rows: the QP fails and the zero command answers. Soft rows: a solved step in U that
    lifts the tool towards the box (the best step the penalty allows)."""
    s = load_scenarios()[3]
    m = low_tool_state(robot, s)
    hard = Nmpc(robot, NmpcConfig(soft_constraints=False, collision_avoidance=False, **NO_BUDGET))
    soft = Nmpc(robot, NmpcConfig(collision_avoidance=False, **NO_BUDGET))
    r_hard = hard.solve(m, (s.p_ref, s.R_ref))
    assert r_hard.status != Status.SOLVED and r_hard.fallback == "zero"
    r = soft.solve(m, (s.p_ref, s.R_ref))
    assert r.status == Status.SOLVED and r.fallback == "none", r.status_text
    assert np.max(np.abs(robot.H @ r.u)) <= robot.omega_max_rad_s * (1 + 1e-9)
    assert np.all(np.abs(r.qdot) <= np.asarray(robot.qdot_max_rad_s) * (1 + 1e-9))
    plant = KinematicPlant(robot, m.base_pose, m.q)
    plant.step(r.u, r.qdot, 0.15)
    assert plant.ee_pose()[0][2] > m.p_world_ee[2] + 0.02       # it climbs back


def test_a_command_that_makes_a_contact_is_refused(robot):
    """An iterate whose first control folds the forearm into the upper arm at full speed is
    never sent whole: the controller sends the largest fraction of it that makes no contact at
    the next instant (the backtracking of ``Nmpc._safe_step``), or refuses it
    (Status.COLLISION_STEP, the zero command) when no fraction does."""
    s = load_scenarios()[5]
    nmpc = Nmpc(robot, NmpcConfig(**NO_BUDGET))
    col = nmpc.ocp.collision
    rng = np.random.default_rng(15)
    found = None
    for _ in range(20000):     # a posture 0.5-3 cm clear of contact and a command into it
        q = rng.uniform(nmpc.ocp.q_lower + 0.2, nmpc.ocp.q_upper - 0.2)
        clear = np.min(col.self_clearances([q])) / CM_PER_M + col.self_margin_m
        if not 0.005 < clear < 0.03:
            continue
        for _ in range(50):
            qdot = rng.choice([-1.0, 1.0], 7) * nmpc.ocp.qdot_max_rad_s
            if np.min(col.self_clearances([q + 0.15 * qdot])) / CM_PER_M + col.self_margin_m < -0.005:
                found = q, qdot
                break
        if found:
            break
    assert found is not None
    q, qdot = found
    m = KinematicPlant(robot, s.initial_base_pose, q).measure()
    real_solve = nmpc.backend.solve

    def bad_iterate(*args, **kwargs):
        out = real_solve(*args, **kwargs)
        out.w[nmpc.ocp.u_slice(0)] = np.concatenate([np.zeros(3), qdot])
        return out

    nmpc.backend.solve = bad_iterate
    r = nmpc.solve(m, (s.p_ref, s.R_ref))
    if r.status == Status.COLLISION_STEP:
        assert r.fallback == "zero"
    else:
        assert r.status == Status.SOLVED and "scaled by" in r.status_text, r.status_text
        fraction = r.step_fraction
        np.testing.assert_allclose(r.qdot, fraction * qdot, atol=1e-12)
        assert fraction < 1.0
    # whatever was sent keeps every covering sphere out of contact at the next instant
    assert np.min(col.self_clearances([q + 0.15 * r.qdot])) / CM_PER_M + col.self_margin_m > -1e-5


def test_set_obstacles_changes_parameters_not_structure(robot):
    nmpc = Nmpc(robot, NmpcConfig(**NO_BUDGET))
    ng = nmpc.ocp.ng_stage
    nmpc.set_obstacles([Obstacle("ball", "sphere", (2.5, 0.0, 1.2), (0.2,))])
    assert nmpc.obstacles[0].name == "ball" and nmpc.ocp.ng_stage == ng
    with pytest.raises(ConfigError):
        nmpc.set_obstacles([Obstacle(f"o{i}", "sphere", (5.0, 5.0, 1.0), (0.1,)) for i in range(MAX_OBSTACLES + 1)])
    with pytest.raises(ConfigError):
        nmpc.set_obstacles([{"name": "dict"}])


@pytest.fixture(scope="module")
def checker():
    from mmpc.plant.contacts import ContactChecker

    c = ContactChecker.standalone("paper")
    yield c
    c.close()


def contacts_along(checker, result, tol_m=1e-3):
    """Every state of a closed loop through PyBullet's exact shapes: the contacts deeper than tol."""
    found = []
    for m in result.states:
        checker.set_configuration(m.q, m.base_pose)
        found += [(float(m.q[0]), c) for c in checker.contacts(tol_m)]
    return found


@pytest.mark.slow
@pytest.mark.parametrize("number", [3, 2])
def test_collision_free_closed_loop(robot, checker, number):
    """With collision avoidance (the default), no state of the loop has a contact deeper than 1 mm
    (PyBullet, exact shapes); scenario 3 converges within 180 s with the default S_p_collision = 50
    (with the paper's S_p = 2 it ends 2.4 mm short: the upper arm rides the chassis row, README),
    scenario 2 (tool up at z 0.5 m) ends at rest short of its goal."""
    s = load_scenarios()[number]
    nmpc = Nmpc(robot, NmpcConfig(**NO_BUDGET))
    r = run_scenario(s, nmpc, t_max_s=180.0, hold_s=5.0, keep_states=True)
    su = r.summary()
    print(f"\nscenario {number}: converged {r.converged} at {r.settled_at_s}, final error "
          f"{r.position_error_m[-1]:.4f} m, failures {r.failures}, fallbacks {su['fallbacks']}")
    assert contacts_along(checker, r) == []
    assert r.max_u_violation <= 1e-9 and r.max_joint_violation_rad <= 1e-9
    if number == 3:
        assert r.converged and r.settled_at_s < 90.0, r.settled_at_s   # 53 s measured (S_p = 2: no, 180 s)
    else:
        assert not r.converged
        last = np.array([st.q for st in r.states[-20:]])
        assert np.max(np.abs(np.diff(last, axis=0))) < 1e-3      # at rest


def test_goals_that_froze_at_their_start_now_move(robot):
    """Two of the seeded random reachable goals of `mmpc bench --start-goals 40` that froze with the
    OCP before issue 18 (every solve "qp failed (hpipm status 2)"): they still freeze with that OCP,
    and move off their start with the soft rows, log det and the kept iterate."""
    from mmpc.nmpc.goals import random_goals, start_freezes
    from mmpc.tools.bench_ocp import FREEZE_CONFIGS

    after = Nmpc(robot, NmpcConfig(**NO_BUDGET))
    before = Nmpc(robot, NmpcConfig(**NO_BUDGET, **FREEZE_CONFIGS["before"]))
    goals = random_goals(robot, load_scenarios(), 40, seed=1, collision=after.ocp.collision)
    for i in (26, 33):
        frozen, why = start_freezes(before, goals[i])
        assert frozen, (i, why)
        frozen, why = start_freezes(after, goals[i])
        assert not frozen, (i, why)


@pytest.mark.slow
def test_an_obstacle_on_the_way_is_avoided():
    """`pedestal` scenario 5 with a ball on the tool's straight path (set_obstacles): with the rows
    every covering sphere stays clear of it (they contain the arm's shapes) and the goal is
    reached; without them the arm passes through it (the check can fail)."""
    from mmpc.model.obstacles import Obstacle

    robot = RobotModel.load("pedestal")
    s = load_scenarios(variant="pedestal")[5]
    ball = (Obstacle("ball", "sphere", (-1.0, 0.0, 1.05), (0.15,)),)
    clearance = {}
    for on in (True, False):
        nmpc = Nmpc(robot, NmpcConfig(collision_avoidance=on, **NO_BUDGET))
        nmpc.set_obstacles(ball)
        r = run_scenario(s, nmpc, t_max_s=60.0, hold_s=3.0, keep_states=True)
        assert r.converged
        col = (nmpc if on else Nmpc(robot, NmpcConfig(**NO_BUDGET))).ocp.collision
        clearance[on] = min(float(np.min(col.world_clearances(state_from_measurement(m.base_pose, m.q, robot), ball)[0]))
                            for m in r.states)
    print(f"\nleast sphere clearance to the ball: with the rows {clearance[True]:.4f} m, without {clearance[False]:.4f} m")
    assert clearance[True] >= 0.0
    assert clearance[False] < 0.0


def test_exact_penalty_leaves_a_feasible_optimum_unchanged(robot):
    """On states where the hard OCP is feasible, the soft one (slacks, L1 penalty) reaches the same
    optimum: costs within 1e-6 relative, first controls within 1e-5, slacks zero (the SQP iterated
    to convergence; no collision rows, so that both are the same problem but for the slacks)."""
    sc = load_scenarios()
    conv = dict(rti_iterations=300, rti_step_tol=1e-11, rti_step_stages=None, qp_tol=1e-12, collision_avoidance=False, **NO_BUDGET)
    hard = Nmpc(robot, NmpcConfig(soft_constraints=False, **conv))
    soft = Nmpc(robot, NmpcConfig(**conv))
    walk = Nmpc(robot, NmpcConfig(collision_avoidance=False, **NO_BUDGET))
    cases = [(sc[2], KinematicPlant(robot, sc[2].initial_base_pose, sc[2].initial_q).measure())]
    for i, k in ((5, 60), (6, 50)):       # into the loops, where (15e) is active (det at 2 eps)
        r = run_scenario(sc[i], walk, t_max_s=k * 0.15, hold_s=0.0, stop_when_settled=False, keep_states=True)
        cases.append((sc[i], r.states[-1]))
    for s, m in cases:
        hard.reset()
        soft.reset()
        a, b = hard.solve(m, (s.p_ref, s.R_ref)), soft.solve(m, (s.p_ref, s.R_ref))
        assert a.status == Status.SOLVED and b.status == Status.SOLVED and a.converged and b.converged
        assert abs(a.cost - b.cost) / abs(a.cost) < 1e-6, (s.id, a.cost, b.cost)
        np.testing.assert_allclose(a.command, b.command, atol=1e-5)
        assert np.max(soft.ocp.slacks(soft._w)) < 1e-8
