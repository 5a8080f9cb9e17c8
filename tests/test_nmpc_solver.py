"""The solver interface: both backends solve the same NLP, commands are always in U, and a
failing solve falls back as documented (never an exception)."""
from __future__ import annotations

import numpy as np
import pytest

from mmpc.model.pose import rot_z
from mmpc.model.prediction import NX
from mmpc.model.prediction import StateIndex as XI
from mmpc.model.robot import RobotModel
from mmpc.model.scenarios import load_scenarios
from mmpc.nmpc import MeasuredState, Nmpc, NmpcConfig, Status
from mmpc.nmpc.closed_loop import KinematicPlant, run_scenario
from mmpc.nmpc.half_turn import half_turn_direction


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load("paper")


@pytest.fixture(scope="module")
def scenarios():
    return load_scenarios()


@pytest.fixture(scope="module")
def fast(robot):
    """The fast backend with the paper's settings; no time budget, so that the states the loops
    below visit do not depend on the machine's load."""
    return Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None))


@pytest.fixture(scope="module")
def converging(robot):
    """Both backends run to convergence (the SQP iterated until its step is below 1e-11), with the
    paper's terminal weight: with S_p_collision = 50 (the default) the full-step Gauss-Newton SQP
    cycles from the cold start of scenario 2 (300 iterations; with the line search, at scenario 4
    after 40 steps: measured), and the weight is not what the same-NLP test is about."""
    paper_S_p = {"S_p_collision": None}
    ipopt = Nmpc(robot, NmpcConfig(backend="ipopt", ipopt_tol=1e-12, max_iter=500, time_budget_s=None, **paper_S_p))
    sqp = Nmpc(robot, NmpcConfig(backend="rti", rti_iterations=300, rti_step_tol=1e-11, rti_step_stages=None, qp_tol=1e-12, **paper_S_p,
                                 rti_iteration_budget_s=None,
                                 time_budget_s=None))
    return ipopt, sqp


def start_of(robot, scenario) -> MeasuredState:
    return KinematicPlant(robot, scenario.initial_base_pose, scenario.initial_q).measure()


def in_U(robot, r, tol=1e-9) -> bool:
    return (np.max(np.abs(robot.H @ r.u)) <= robot.omega_max_rad_s * (1 + tol)
            and np.all(np.abs(r.qdot) <= np.asarray(robot.qdot_max_rad_s) * (1 + tol)))


@pytest.fixture(scope="module")
def test_states(robot, scenarios, fast):
    """Two scenario starts and states along closed loops (fixed steps).

    Not the other starts: there the residuals are large (up to a half turn of orientation
    error) and the full-step Gauss-Newton SQP, without the Lagrangian's curvature, cycles
    from a cold start (measured); 25 periods into every loop it converges in 2-20 iterations."""
    cases = [(f"start of scenario {i}", start_of(robot, scenarios[i]), scenarios[i]) for i in (2, 7)]
    for i, k in ((1, 150), (3, 75), (4, 40), (5, 25), (6, 50), (8, 100)):
        r = run_scenario(scenarios[i], fast, t_max_s=k * 0.15, hold_s=0.0, stop_when_settled=False, keep_states=True)
        cases.append((f"scenario {i} after {k} steps", r.states[-1], scenarios[i]))
    return cases


def _assert_same_optimum(first: Nmpc, second: Nmpc, test_states, names: tuple[str, str]) -> None:
    """On each state both reach a converged solution with costs within 1e-6 relative and first
    controls within 1e-5."""
    for name, m, s in test_states:
        first.reset()
        second.reset()
        a = first.solve(m, (s.p_ref, s.R_ref))
        b = second.solve(m, (s.p_ref, s.R_ref))
        for r in (a, b):
            assert r.status == Status.SOLVED and r.converged, (name, r.status_text)
        rel = abs(a.cost - b.cost) / abs(a.cost)
        print(f"\n{name}: {names[0]} J = {a.cost:.10g} ({a.iterations} it), {names[1]} J = {b.cost:.10g} "
              f"({b.iterations} it), rel {rel:.1e}")
        assert rel < 1e-6, name
        np.testing.assert_allclose(a.command, b.command, atol=1e-5, err_msg=name)


def test_both_backends_solve_the_same_nlp(converging, test_states):
    """On the same state, IPOPT (exact Hessian) and the Gauss-Newton SQP iterated to convergence
    reach the same optimum: costs within 1e-6 relative, first controls within 1e-5."""
    ipopt, sqp = converging
    _assert_same_optimum(ipopt, sqp, test_states, ("ipopt", "sqp"))


def test_ipopt_without_the_singularity_curvature_reaches_the_same_optimum(robot, converging, test_states):
    """``ipopt_hessian="no_singularity_curvature"`` changes IPOPT's steps, not the NLP: on the
    same states it reaches the exact Hessian's optimum."""
    exact, _ = converging
    partial = Nmpc(robot, NmpcConfig(backend="ipopt", ipopt_hessian="no_singularity_curvature", ipopt_tol=1e-12, S_p_collision=None,
                                     max_iter=500, time_budget_s=None))
    assert len(partial.ocp.singularity_rows) == partial.config.horizon * partial.config.singularity_substeps
    _assert_same_optimum(exact, partial, test_states, ("exact", "without (15e) curvature"))


def test_commands_always_in_U(robot, fast, scenarios):
    rng = np.random.default_rng(7)
    for i in range(1, 9):
        s = scenarios[i]
        fast.reset()
        q = np.clip(s.initial_q + rng.normal(0, 0.3, 7), robot.q_lower + 0.1, robot.q_upper - 0.1)
        m = KinematicPlant(robot, s.initial_base_pose, q).measure()
        r = fast.solve(m, (s.p_ref, s.R_ref))
        assert in_U(robot, r)
        assert r.predicted_p_world_ee.shape == (fast.N + 1, 3)
        np.testing.assert_allclose(r.predicted_p_world_ee[0], m.p_world_ee)


def infeasible_state(robot, scenario) -> MeasuredState:
    """Joint 4 beyond its upper limit by more than one period at full speed can undo: no feasible plan."""
    q = np.array(scenario.initial_q, float)
    q[3] = robot.q_upper[3] + 0.3
    return KinematicPlant(robot, scenario.initial_base_pose, q).measure()


@pytest.mark.parametrize("backend", ["rti", "ipopt"])
def test_infeasible_state_gives_zero_command(robot, scenarios, backend, fast):
    nmpc = fast if backend == "rti" else Nmpc(robot, NmpcConfig(backend="ipopt"))
    nmpc.reset()
    s = scenarios[2]
    r = nmpc.solve(infeasible_state(robot, s), (s.p_ref, s.R_ref))
    assert r.status != Status.SOLVED
    assert r.fallback == "zero"
    np.testing.assert_array_equal(r.command, np.zeros(10))


def test_failed_solve_after_a_good_one_uses_the_shifted_plan_if_feasible(robot, scenarios):
    """A solve that overruns its budget returns the next control of the last good plan while the
    rest of that plan is feasible from the measured state; zero once the plan is used up, and
    zero at once from a state the plan cannot serve."""
    nmpc = Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None))
    s = scenarios[3]
    plant = KinematicPlant(robot, s.initial_base_pose, s.initial_q)
    for _ in range(30):
        r = nmpc.solve(plant.measure(), (s.p_ref, s.R_ref))
        plant.step(r.u, r.qdot, 0.15)
    good = nmpc.solve(plant.measure(), (s.p_ref, s.R_ref))
    assert good.fallback == "none"
    nmpc.config = nmpc.config.with_(time_budget_s=1e-7)      # every solve from now on overruns
    for k in range(1, nmpc.N):
        plant.step(r.u if k > 1 else good.u, r.qdot if k > 1 else good.qdot, 0.15)
        r = nmpc.solve(plant.measure(), (s.p_ref, s.R_ref))
        assert r.status == Status.TIME_BUDGET
        assert r.fallback == "shifted", k
        np.testing.assert_allclose(r.command, good.planned_controls[k], rtol=1e-9, atol=1e-12)
        assert in_U(robot, r)
    r = nmpc.solve(plant.measure(), (s.p_ref, s.R_ref))
    assert r.fallback == "zero"                               # the plan is used up
    np.testing.assert_array_equal(r.command, np.zeros(10))
    # a fresh plan, then an infeasible state: the tail is no longer feasible -> zero
    nmpc.config = nmpc.config.with_(time_budget_s=None)
    nmpc.reset()
    assert nmpc.solve(plant.measure(), (s.p_ref, s.R_ref)).fallback == "none"
    nmpc.config = nmpc.config.with_(time_budget_s=1e-7)
    r = nmpc.solve(infeasible_state(robot, s), (s.p_ref, s.R_ref))
    assert r.fallback == "zero"


def test_time_budget_overrun_falls_back(robot, scenarios):
    nmpc = Nmpc(robot, NmpcConfig(time_budget_s=1e-7))
    s = scenarios[1]
    r = nmpc.solve(start_of(robot, s), (s.p_ref, s.R_ref))
    assert r.status == Status.TIME_BUDGET
    assert r.fallback == "zero"     # no earlier plan
    assert in_U(robot, r)


def test_bad_input_never_raises(robot, fast, scenarios):
    s = scenarios[1]
    m = start_of(robot, s)
    bad = MeasuredState(m.base_pose, np.full(7, np.nan), m.p_world_ee, m.R_world_ee)
    r = fast.solve(bad, (s.p_ref, s.R_ref))
    assert r.status == Status.BAD_INPUT and r.fallback == "zero"
    r = fast.solve(m, (np.array([0.0, 0.0]), s.R_ref))
    assert r.status == Status.BAD_INPUT and r.fallback == "zero"
    r = fast.solve(None, None)
    assert r.fallback == "zero" and r.status in (Status.BAD_INPUT, Status.EXCEPTION)


def test_a_checked_state_gives_the_same_x_hat_unchecked(robot, scenarios):
    """Nmpc trusts a CheckedState (checked once, at the planner's boundary): the same x_hat, bit for
    bit, as the checked path of a plain MeasuredState, and no second finiteness check."""
    from mmpc.nmpc.controller import CheckedState, _state
    m = start_of(robot, scenarios[3])
    checked = CheckedState(m.base_pose, m.q, m.p_world_ee, m.R_world_ee)
    np.testing.assert_array_equal(_state(checked), _state(m))
    assert _state(MeasuredState(m.base_pose, np.full(7, np.nan), m.p_world_ee, m.R_world_ee)) is None
    assert np.isnan(_state(CheckedState(m.base_pose, np.full(7, np.nan), m.p_world_ee, m.R_world_ee))).any()


def test_half_turn_direction(robot, scenarios):
    """Scenario 8 (Rz(pi) from the identity): the seed turns negatively about z, where q5 has
    4.55 rad of range instead of 1.25; no seed a quarter turn away."""
    s = scenarios[8]
    m = start_of(robot, s)
    choice = half_turn_direction(m.R_world_ee, s.R_ref, m.q, m.base_pose[2], robot, threshold_rad=0.35)
    assert choice is not None
    qdot, _ = choice
    omega = rot_z(m.base_pose[2]) @ robot.jacobian_base(m.q)[3:6] @ qdot
    assert omega[2] < 0 and abs(omega[2]) > 10 * np.linalg.norm(omega[:2])
    assert half_turn_direction(m.R_world_ee, scenarios[2].R_ref, m.q, 0.0, robot, 0.35) is None


def test_a_command_whose_path_crosses_the_singular_set_between_the_substeps_is_not_sent(fast, robot):
    """The next-instant check samples det(J J^T) along the whole commanded joint path, not only at
    the OCP's substeps: a state and command logged in paper scenario 8 with S_p = 50 (the stack,
    t = 3.0 s; issue 13) pass det >= 1.5 eps at the four substeps and the end, yet the straight
    path goes through det 5e-12 at 96 ms (the plant counted it). The check refuses it; a path
    that stays above the threshold passes."""
    q0 = np.array([-0.374653, -1.018854, -1.218695, 0.278429, -1.218771, -1.082697, -0.091429])
    qdot = np.array([-0.5, 8e-06, -0.5, -0.5, -0.5, -0.5, 0.5])
    tau, cfg = fast.config.tau_s, fast.config
    eps_check = cfg.singularity_check_factor * cfg.eps_manipulability
    M = cfg.singularity_substeps
    coarse = [robot.manipulability(q0 + (j / M) * tau * qdot) for j in range(M + 1)]
    fine = [robot.manipulability(q0 + s * qdot) for s in np.linspace(0.0, tau, 361)]
    assert min(coarse) >= eps_check and min(fine) < 1e-10      # what the substeps alone would accept
    x_hat = np.zeros(NX)
    x_hat[XI.q] = q0
    u = np.concatenate([np.zeros(3), qdot])
    assert not fast._step_keeps_manipulability(x_hat, u)
    assert fast._step_keeps_manipulability(x_hat, 0.0 * u)     # standing still keeps det
    assert fast._step_keeps_manipulability(x_hat, 0.05 * u)    # 0.4 mrad: det stays above 1e-5
    # the points (both ends among them): at most singularity_check_step_rad apart at full speed
    assert fast._path_s[0] == 0.0 and fast._path_s[-1] == 1.0
    assert tau * np.max(robot.qdot_max_rad_s) * float(np.max(np.diff(fast._path_s))) <= cfg.singularity_check_step_rad


def test_a_command_that_would_cross_the_singularity_threshold_is_not_sent(robot, scenarios):
    """A solver iterate whose first control takes det(J J^T) below eps at the next instant (as a
    real-time iteration cut off by its budget can return) is never sent whole: the largest
    fraction of it that keeps the threshold is sent (``Nmpc._safe_step``), or, when none does,
    it is refused and the fallback answers."""
    nmpc = Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None))
    s = scenarios[1]
    measured = start_of(robot, s)
    q0 = np.asarray(measured.q, float)
    # straight up (q = 0) is singular: full speed towards it on the bent joints 2, 4, 6
    qdot_bad = -np.sign(q0) * np.asarray(robot.qdot_max_rad_s) * (np.abs(q0) > 0)
    tau = nmpc.config.tau_s
    assert robot.manipulability(q0 + tau * qdot_bad) < nmpc.config.eps_manipulability < robot.manipulability(q0)

    good = nmpc.solve(measured, (s.p_ref, s.R_ref))          # a good plan first, for the fallback
    assert good.fallback == "none"
    assert robot.manipulability(q0 + tau * good.qdot) >= nmpc.config.eps_manipulability * (1 - 1e-6)

    real_solve = nmpc.backend.solve

    def bad_iterate(*args, **kwargs):
        out = real_solve(*args, **kwargs)
        out.w[nmpc.ocp.u_slice(0)] = np.concatenate([np.zeros(3), qdot_bad])
        return out

    nmpc.backend.solve = bad_iterate
    r = nmpc.solve(measured, (s.p_ref, s.R_ref))
    if r.status == Status.SINGULAR_STEP:
        assert r.fallback in ("shifted", "zero")
    else:
        assert r.status == Status.SOLVED and "scaled by" in r.status_text, r.status_text
        fraction = r.step_fraction
        assert fraction < 1.0 and np.allclose(r.qdot, fraction * qdot_bad)
    assert robot.manipulability(q0 + tau * r.qdot) >= min(nmpc.config.eps_manipulability, robot.manipulability(q0))


def _long_horizon_iterations(robot, scenarios, line_search: bool) -> list[int]:
    """SQP iterations of N = 40 solves (at most 10 each, no budgets) along the first states of
    scenario 7's N = 5 loop, with the paper's terminal weight (with S_p_collision = 50 the line search
    ends at its limit too: 4 of 12 solves under 10 iterations, measured)."""
    s = scenarios[7]
    loop = Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None, S_p_collision=None))
    states = run_scenario(s, loop, t_max_s=12 * 0.15, hold_s=0.0, stop_when_settled=False, keep_states=True).states
    nmpc = Nmpc(robot, NmpcConfig(horizon=40, time_budget_s=None, rti_iteration_budget_s=None,
                                  rti_line_search=line_search, S_p_collision=None, rti_step_stages=None))
    return [nmpc.solve(m, (s.p_ref, s.R_ref)).iterations for m in states[:12]]


@pytest.mark.slow
def test_line_search_ends_the_full_step_cycles_at_a_long_horizon(robot, scenarios):
    """Full Gauss-Newton steps cycle at N = 40 (measured: every solve of scenario 7's first 40
    states at the iteration limit, the steps alternating); backtracking on the merit converges."""
    full = _long_horizon_iterations(robot, scenarios, line_search=False)
    searched = _long_horizon_iterations(robot, scenarios, line_search=True)
    assert sum(i >= 10 for i in full) >= 8, full
    assert sum(i < 10 for i in searched) >= 8 and sum(searched) < sum(full), searched


def test_profile_parts_of_a_solve(robot, scenarios, fast):
    """Nmpc.profile: every part timed, none negative, together no more than the solve's CPU time."""
    s = scenarios[3]
    r = fast.solve(start_of(robot, s), (s.p_ref, s.R_ref))
    prof = fast.profile
    parts = ("broad_phase_s", "linearisation_s", "qp_s", "line_search_s", "safe_step_s")
    assert set(parts) | {"hpipm_s", "qp_iterations"} <= set(prof)
    assert all(prof[k] >= 0.0 for k in prof)
    assert prof["qp_iterations"] >= r.iterations and prof["hpipm_s"] <= prof["qp_s"] + 1e-4
    assert sum(prof[k] for k in parts) <= r.solve_cpu_time_s + 1e-4


def test_simulated_tail_starts_the_last_defect_at_zero(robot, scenarios):
    """shift_simulate_tail: the warm start's new last state is the model's successor (eq. 11) of the
    shifted last state under the repeated control; without it, a copy (a non-zero last defect)."""
    s = scenarios[3]
    for simulate in (True, False):
        nmpc = Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None, shift_simulate_tail=simulate,
                                      collision_avoidance=False))
        assert nmpc.solve(start_of(robot, s), (s.p_ref, s.R_ref)).success
        nmpc._shift_guess()
        X, U = nmpc.ocp.unpack(nmpc._w)
        successor = np.asarray(nmpc.ocp.model.f_mm_fn(X[-2], U[-1], nmpc.config.tau_s)).ravel()
        defect = float(np.max(np.abs(successor - X[-1])))
        if simulate:
            assert defect < 1e-12
        else:
            assert defect > 1e-6 and np.array_equal(X[-1], X[-2])


@pytest.mark.slow
def test_stopping_test_on_the_first_stages_stops_no_later(robot, scenarios):
    """rti_step_stages = 1: the SQP stops once the first stage's step is small, whatever the tail
    does: never more iterations than the test on the whole step, and fewer somewhere along the
    first states of scenario 1 at N = 40 with the line search (its tail cycles, README)."""
    s = scenarios[1]
    loop = Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None))
    states = run_scenario(s, loop, t_max_s=12 * 0.15, hold_s=0.0, stop_when_settled=False, keep_states=True).states
    counts = {}
    for stages in (None, 1):
        nmpc = Nmpc(robot, NmpcConfig(horizon=40, time_budget_s=None, rti_iteration_budget_s=None,
                                      rti_line_search=True, rti_step_stages=stages))
        counts[stages] = [nmpc.solve(m, (s.p_ref, s.R_ref)).iterations for m in states]
    assert counts[1][0] <= counts[None][0] and sum(counts[1]) < sum(counts[None]), counts


def test_levenberg_marquardt_keeps_the_fixed_point(robot, scenarios):
    """rti_regularisation adds lm |dw|^2 / 2 to each QP: it changes the steps, not the SQP's fixed
    points (the KKT points). From the converged solution of the plain Gauss-Newton SQP one regularised
    iteration stays there, and away from it the regularised QP takes the shorter step. (The cycle
    damping only scales a step: it cannot move a fixed point either.)"""
    s = scenarios[3]
    conv = dict(rti_iterations=300, rti_step_tol=1e-11, rti_step_stages=None, qp_tol=1e-12, collision_avoidance=False,
                time_budget_s=None, rti_iteration_budget_s=None)
    plain = Nmpc(robot, NmpcConfig(**conv))
    m = run_scenario(s, plain, t_max_s=20 * 0.15, hold_s=0.0, stop_when_settled=False, keep_states=True).states[-1]
    plain.reset()
    r = plain.solve(m, (s.p_ref, s.R_ref))
    assert r.converged, r.status_text
    p = plain.ocp.parameters(s.p_ref, s.R_ref)
    w_opt = plain._w.copy()
    first = dict(lbw=plain._lbw, ubw=plain._ubw, p=p, time_budget_s=None, max_iterations=1)
    lm = Nmpc(robot, NmpcConfig(**conv, rti_regularisation=1.0))
    lm.backend.lbg[:] = plain.backend.lbg
    at_opt = lm.backend.solve(w_opt, plain._lam_g, plain._lam_w, **first)
    assert at_opt.status == Status.SOLVED
    assert np.max(np.abs(at_opt.w - w_opt)) < 1e-8
    # away from it (the shifted guess of the next period): the regularised step is the shorter one
    plain._shift_guess()
    w0 = plain._w.copy()
    step_plain = plain.backend.solve(w0, plain._lam_g, plain._lam_w, **first).w - w0
    step_lm = lm.backend.solve(w0, plain._lam_g, plain._lam_w, **first).w - w0
    assert 0.0 < np.linalg.norm(step_lm) < np.linalg.norm(step_plain)


@pytest.mark.slow
def test_levenberg_marquardt_and_cycle_damping_end_the_two_cycles_at_a_long_horizon(robot, scenarios):
    """Full Gauss-Newton steps at N = 40 reverse every other iteration (measured: 68 of 80 replayed
    solves end at the limit in a 2-cycle, README); the regularised and the damped SQP do not: fewer
    solves at the iteration limit along the first states of scenario 7, with today's terminal weight."""
    s = scenarios[7]
    loop = Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None))
    states = run_scenario(s, loop, t_max_s=12 * 0.15, hold_s=0.0, stop_when_settled=False, keep_states=True).states
    at_limit = {}
    for name, changes in (("full", {}), ("lm", {"rti_regularisation": 1.0}), ("damped", {"rti_cycle_damping": True})):
        nmpc = Nmpc(robot, NmpcConfig(horizon=40, time_budget_s=None, rti_iteration_budget_s=None,
                                      rti_step_stages=None, **changes))   # the test on the whole step
        at_limit[name] = sum(nmpc.solve(m, (s.p_ref, s.R_ref)).iterations >= 10 for m in states[:12])
    assert at_limit["full"] >= 8, at_limit
    assert at_limit["lm"] < at_limit["full"] and at_limit["damped"] < at_limit["full"], at_limit


def test_trace_records_each_sqp_iteration(robot, scenarios, fast):
    """RtiBackend.trace (for `mmpc bench --cycles`): one (QP step, multipliers) per SQP iteration; the
    stopping test (rti_step_stages 1) reads the command's part of the last step; off again: nothing kept."""
    s = scenarios[4]
    fast.reset()
    fast.backend.trace = []
    r = fast.solve(start_of(robot, s), (s.p_ref, s.R_ref))
    trace, fast.backend.trace = fast.backend.trace, None
    assert r.success and len(trace) == r.iterations >= 1
    dw, lam = trace[-1]
    assert dw.shape == (fast.ocp.nw,) and lam.shape == fast.backend.lbg.shape
    first = np.max(np.abs(dw[: fast.ocp.block]))
    assert (first < fast.config.rti_step_tol) == r.converged
    fast.solve(start_of(robot, s), (s.p_ref, s.R_ref))
    assert fast.backend.trace is None
