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
