"""Issues 13 / 18: a random goal the NMPC gets stuck on is recovered by the posture recovery and converges.

The production path in process: :class:`mmpc.planner.core.PlannerCore` with the NMPC it builds
itself (the shipped OCP: collision rows, S_p_collision), the shipped progress and convergence
settings, against the exact kinematic plant (mmpc.nmpc.closed_loop). The goal is goal 22 of
``launch_configs/goals/random_1.yaml`` (from Table 1's start 6): the whole stack and this loop both
come to rest 23 mm short with the upper arm's proximal sphere on the chassis row (measured: stuck
at 69 s). The posture recovery's IK finds a contact-free posture and the drive there takes the arm
off that row: converged at 93 s (7 s of wall time). With the cold re-seed instead it gives up:
the check can fail.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from mmpc.model.robot import cached_robot
from mmpc.model.scenarios import load_scenarios
from mmpc.nmpc.closed_loop import KinematicPlant
from mmpc.paths import LAUNCH_DIR
from mmpc.plant.contacts import ContactChecker
from mmpc.planner.core import POSTURE_WAIT_TEXT, PlannerCore, PlannerStep, StateSnapshot
from mmpc.planner.params import GoalPose, PlannerParams
from mmpc.tools.goals import GoalSet, shipped_nmpc_config
from mmpc.tools.progress_replay import planner_settings

pytestmark = pytest.mark.slow

T_MAX_S = 150.0
GOAL_ID = 22
CONTACT_EVERY = 10          # periods between two exact contact checks of the path


def _run(recovery: str, background: bool = False):
    robot = cached_robot("paper")
    goal = next(g for g in GoalSet.load(LAUNCH_DIR / "goals" / "random_1.yaml").goals if g.id == GOAL_ID)
    scenario = load_scenarios()[goal.start_scenario]
    progress, convergence = planner_settings(LAUNCH_DIR / "default.yaml")   # the shipped settings
    nmpc = replace(shipped_nmpc_config(), time_budget_s=None, rti_iteration_budget_s=None)
    params = replace(PlannerParams(), nmpc=nmpc, scenario=goal.start_scenario, convergence=convergence,
                     goal=GoalPose(tuple(goal.p_world_m), tuple(goal.zyx_rad)),
                     progress=replace(progress, recovery=recovery))
    core = PlannerCore(params, robot=robot, wall_clock_budgets=False, background_recovery=background)
    plant = KinematicPlant(robot, scenario.initial_base_pose, scenario.initial_q)
    lo, hi = np.asarray(robot.q_lower), np.asarray(robot.q_upper)
    H, omega_max, qdot_max = np.asarray(robot.H), float(robot.omega_max_rad_s), np.asarray(robot.qdot_max_rad_s)
    checker = ContactChecker.standalone("paper")
    events, contacts, waits = [], [], 0
    try:
        for k in range(int(T_MAX_S * 1e9 / core.tau_ns)):
            m = plant.measure()
            assert np.all(m.q >= lo - 1e-9) and np.all(m.q <= hi + 1e-9), (k, m.q)
            assert robot.manipulability(m.q) >= nmpc.eps_manipulability, k
            if k % CONTACT_EVERY == 0:
                checker.set_configuration(m.q, base_pose=tuple(m.base_pose))
                contacts += [str(c) for c in checker.contacts(tol_m=0.0)]
            step = core.step(StateSnapshot.from_pose(k * core.tau_ns, m.base_pose, m.q, m.p_world_ee, m.R_world_ee),
                             k * core.tau_ns)
            assert isinstance(step, PlannerStep), step
            assert np.max(np.abs(H @ step.u)) <= omega_max * (1 + 1e-9) and np.all(np.abs(step.qdot) <= qdot_max * (1 + 1e-9))
            if step.status_text == POSTURE_WAIT_TEXT:   # held at rest while the IK runs: at the wall clock's pace
                waits += 1
                time.sleep(params.tau_s)
            events += [(k * core.tau_ns * 1e-9, e) for e in step.progress_events]
            if step.converged or core.progress.holding:
                break
            plant.step(step.u, step.qdot, params.tau_s)
    finally:
        checker.close()
        core.close()
    return core, step, events, contacts, waits


@pytest.mark.parametrize("background", [False, True], ids=["lockstep", "realtime_thread"])
def test_a_goal_stuck_on_the_chassis_row_is_recovered_by_the_posture_recovery_and_converges(background):
    core, step, events, contacts, waits = _run("posture", background)
    for t, e in events:
        print(f"\nt={t:.2f} {e.kind}: {e.reason}")
    kinds = [e.kind for _, e in events]
    assert kinds[:3] == ["stuck", "recovery_posture", "posture_done"], kinds
    assert "q_ik=[" in events[1][1].reason and "reach the goal" in events[1][1].reason
    assert events[0][1].position_error_m > 0.01              # stuck well short (23 mm measured)
    assert step.converged and not core.progress.holding, f"{step.position_error_m * 1e3:.2f} mm at the end"
    assert contacts == []
    assert core.counters()["posture_recoveries"] == 1
    # realtime: the IK ran in the worker thread while the robot was held at rest (a period at least)
    assert (waits >= 1) if background else waits == 0


def test_the_cold_reseed_alone_gives_up_on_the_same_goal():
    core, step, events, _, _ = _run("reseed")
    assert [e.kind for _, e in events] == ["stuck", "gave_up"]
    assert core.progress.holding and step.position_error_m > 0.01
