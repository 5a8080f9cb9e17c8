"""States logged in whole-stack runs that went wrong, replayed into the NMPC (issues 13 and 18).

Each test starts from a state (base pose, arm joints) and the goal of a logged lockstep run, and
asserts what the controller does there; each failed before the fix it documents."""
from __future__ import annotations

import numpy as np
import pytest

from mmpc.model.pose import rot_zyx
from mmpc.model.prediction import NX
from mmpc.model.prediction import ControlIndex as UI
from mmpc.model.prediction import StateIndex as XI
from mmpc.model.robot import cached_robot
from mmpc.nmpc import MeasuredState, Nmpc, NmpcConfig
from mmpc.nmpc.closed_loop import KinematicPlant
from mmpc.paths import LAUNCH_DIR
from mmpc.tools.goals import GoalSet


def _goal(file: str, goal_id: int) -> tuple[np.ndarray, np.ndarray]:
    g = next(g for g in GoalSet.load(LAUNCH_DIR / "goals" / file).goals if g.id == goal_id)
    return np.asarray(g.p_world_m, float), rot_zyx(*g.zyx_rad)


def _measured(robot, base_pose, q) -> MeasuredState:
    base_pose, q = np.asarray(base_pose, float), np.asarray(q, float)
    p, R = robot.fk_world_ee(base_pose, q)
    return MeasuredState(base_pose, q, p, R)


@pytest.fixture(scope="module")
def pedestal_nmpc():
    """The shipped OCP (collision rows, S_p_collision 50) on the pedestal variant, no time budgets."""
    return Nmpc(cached_robot("pedestal"), NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None))


# pedestal goal 31 of random_1_pedestal.yaml, from scenario 3's start: the stack's state at t = 15.3 s
# (`mmpc bench --goals launch_configs/goals/random_1_pedestal.yaml --only 31`, before the fix: every
# later solve refused, the zero command sent, gave up at 45.3 s 1.60 m from the goal)
GOAL_31_BASE = (-0.699484, 1.999909, 0.000352)
GOAL_31_Q = (0.494772, -1.861072, 1.845575, 0.237836, -2.194943, -1.559375, 1.34056)


def test_far_goal_with_the_arm_on_the_elbow_singularity_drives_the_base_instead_of_freezing(pedestal_nmpc):
    """The arm, stretched toward a goal 1.6 m away, sits at det(J J^T) = 2 eps 7 mrad from the
    elbow's singular set (q4 = 0.2305 rad: the wrist centre on the shoulder-elbow line). The
    OCP's plan drives the base at full speed and swings q4 across that set between its four
    substeps; every fraction of the first control crosses it, so the exact path check refuses
    them all. Before: the zero command, the same state, the same plan next period, for good.
    Now: the base's twist alone, the arm held (det unchanged), and the robot closes in."""
    nmpc, robot = pedestal_nmpc, pedestal_nmpc.robot
    p_goal, R_goal = _goal("random_1_pedestal.yaml", 31)
    nmpc.reset()
    solved = {}
    real_solve = nmpc.backend.solve

    def spy(*args, **kwargs):
        solved["out"] = out = real_solve(*args, **kwargs)
        return out

    nmpc.backend.solve = spy
    try:
        measured = _measured(robot, GOAL_31_BASE, GOAL_31_Q)
        r = nmpc.solve(measured, (p_goal, R_goal))
    finally:
        nmpc.backend.solve = real_solve
    x_hat = np.zeros(NX)
    x_hat[XI.q] = GOAL_31_Q
    first = np.asarray(solved["out"].w[nmpc.ocp.u_slice(0)], float)
    # why: the solver's own first control crosses the singular set at every fraction tried
    assert all(not nmpc._step_keeps_manipulability(x_hat, a * first) for a in nmpc.STEP_FRACTIONS)
    assert np.linalg.norm(first[UI.u]) > 0.07                              # the base at full speed
    # what is sent: the base's twist, the arm held, as a solved command
    assert r.fallback == "none" and r.success, r.status_text
    assert "the base's twist only" in r.status_text
    assert np.array_equal(r.qdot, np.zeros(7)) and np.allclose(r.u, first[UI.u])
    plant = KinematicPlant(robot, GOAL_31_BASE, GOAL_31_Q)
    e0 = float(np.linalg.norm(plant.measure().p_world_ee - p_goal))
    zero = []
    for _ in range(20):                      # 3 s of the in-process loop from there
        m = plant.measure()
        r = nmpc.solve(m, (p_goal, R_goal))
        if r.fallback == "zero":
            zero.append(r.status_text)
        plant.step(r.u, r.qdot, nmpc.config.tau_s)
        assert robot.manipulability(plant.q) >= 1.5e-6 * (1 - 1e-6)
    e1 = float(np.linalg.norm(plant.measure().p_world_ee - p_goal))
    # the base at 0.076 m/s: 0.23 m in 3 s (measured 0.156 m: one zero command, a failed QP)
    assert len(zero) <= 2 and e0 - e1 > 0.12, (e0, e1, zero)


# paper goal 23 of random_1.yaml, from scenario 8's start (`mmpc bench --goals launch_configs/goals/random_1.yaml
# --only 23`, S_p_collision 50): the plant's true state at t = 3.30 s, at rest after a zero command
# (ground-truth base pose, joint states), and the five commands the planner sent from there
GOAL_23_BASE_330 = (1.870941, -1.797429, 0.0)
GOAL_23_Q_330 = (0.220581, -1.018857, -0.951126, 0.239316, 0.653715, -1.157893, -1.33117)
GOAL_23_COMMANDS = [  # (state's t s, base twist, joint speeds rad/s)
    (3.30, (0.0, 0.0762, 0.0), (-0.5, 0.067042, 0.221173, 0.5, 0.385002, 0.5, -0.5)),
    (3.45, (0.0, 0.0762, 0.0), (-0.5, 0.036477, 0.237939, 0.293602, 0.433215, 0.207993, -0.5)),
    (3.60, (0.0, 0.0762, 0.0), (-0.5, 0.038155, 0.225744, 0.002686, 0.444571, 0.00767, -0.5)),
    (3.75, (0.0, 0.0762, 0.0), (-0.354759, 0.008962, 0.214302, -0.292753, 0.385997, -0.184958, -0.5)),
    (3.90, (0.0, 0.0762, 0.0), (-0.340956, -0.149111, 0.156654, -0.5, 0.342808, -0.499352, -0.5)),
]
GOAL_23_BASE_390 = (1.871201, -1.752329, -2.5e-05)   # the estimator's, as the planner saw it
GOAL_23_Q_390 = (-0.05638, -0.996487, -0.816236, 0.314846, 0.900957, -1.07838, -1.631104)


def _replay_on_the_plant(robot, commands) -> list[np.ndarray]:
    """The logged state of 3.30 s in PyBullet, then ``commands`` a period each: q at every physics step."""
    from mmpc.plant.command import Command
    from mmpc.plant.core import InitialState, PlantSim
    from mmpc.plant.params import PlantParams

    qs = []
    with PlantSim(PlantParams(variant="paper", mode="lockstep", watchdog_s=60.0, contact_check_every_steps=0),
                  InitialState(*GOAL_23_BASE_330, GOAL_23_Q_330), model=robot) as sim:
        for u, qdot in commands:
            sim.submit(Command(sim.t_ns, sim.t_ns, tuple(u), tuple(qdot)))
            for _ in sim.step_period():
                qs.append(sim.arm_q.copy())
    return qs


def test_a_command_that_lands_on_the_bound_at_full_speed_must_leave_room_for_the_drives_to_stop():
    """Paper goal 23: 1 manipulability episode at the plant (det(J J^T) 9.6e-7 < eps for 0.15 s; the
    monitor's 'worst_det' 3.7e-8 is the excess eps - det). The command of 3.90 s drove q4 at 0.5 rad/s
    to land exactly on the OCP's bound 2 eps at 4.05 s, 7 mrad from the elbow's singular set; its whole
    straight path keeps 1.5 eps, so the path check passed it. The solve of 4.05 s was refused (a plan
    across that set) and the zero command answered: the torque-limited drives ran on 1.2 mrad (q4) while
    braking, and det halved. Replayed here on PyBullet from the logged state of 3.30 s, exactly; the
    check now also asks that a stop at the next instant keep eps (``singularity_check_brake_s``), so that
    command is scaled down, and a stop after the scaled one keeps det above eps."""
    robot = cached_robot("paper")
    eps, tau = 1e-6, 0.15
    zero = ((0.0,) * 3, (0.0,) * 7)
    qs = _replay_on_the_plant(robot, [c[1:] for c in GOAL_23_COMMANDS] + [zero])
    steps = len(qs) // (len(GOAL_23_COMMANDS) + 1)
    q_405 = qs[len(GOAL_23_COMMANDS) * steps - 1]
    assert np.max(np.abs(q_405 - GOAL_23_Q_390 - tau * np.array(GOAL_23_COMMANDS[-1][2]))) < 5e-5   # on its line
    assert abs(robot.manipulability(q_405) - 2 * eps) < 0.01 * eps                   # on the OCP's bound
    dets_stopping = [robot.manipulability(q) for q in qs[len(GOAL_23_COMMANDS) * steps:]]
    assert min(dets_stopping) < eps                                                  # the plant's episode
    assert q_405[3] - qs[-1][3] > 1e-3                                               # q4 ran on > 1 mrad

    nmpc = Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None))
    q0, qdot = np.array(GOAL_23_Q_390), np.array(GOAL_23_COMMANDS[-1][2])
    path = [robot.manipulability(q0 + s * qdot) for s in np.linspace(0.0, tau, 301)]
    assert min(path) >= 1.5 * eps                            # what the path check alone accepts
    x_hat = np.zeros(NX)
    x_hat[XI.q] = q0
    u = np.concatenate([GOAL_23_COMMANDS[-1][1], qdot])
    assert nmpc._step_keeps_manipulability(x_hat, u)         # the path check passes it, as before
    assert not nmpc._stop_keeps_manipulability(x_hat, u)     # refused now: no room to stop
    r = nmpc._safe_step(x_hat, _measured(robot, GOAL_23_BASE_390, q0), u, "solved")
    alpha = r[1]
    assert alpha == 0.5 and np.allclose(r[0], alpha * u), r[3]   # the command halved
    scaled = [c[1:] for c in GOAL_23_COMMANDS[:-1]] + [(alpha * u[:3], alpha * qdot), zero]
    qs = _replay_on_the_plant(robot, scaled)
    assert min(robot.manipulability(q) for q in qs[(len(GOAL_23_COMMANDS) - 1) * steps:]) >= eps
