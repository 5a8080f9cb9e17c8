"""Issue 18: a goal that is reachable but blocked by a joint-limit corner produces ``stuck`` in bounded time.

The production path in process: :class:`mmpc.planner.core.PlannerCore` with the NMPC it builds
itself and its :class:`mmpc.planner.progress.ProgressSupervisor`, the shipped progress and
convergence settings, against the exact kinematic plant (mmpc.nmpc.closed_loop). The goal is
Table 1's scenario 4 (a half turn of the tool, Rz(pi)), which the planner reaches with its
half-turn first guess (tests/test_nmpc_closed_loop.py); without it (``half_turn_seed: false``)
the first solves turn the arm the way with little headroom and it comes to rest 80 mm short with
q5 and q6 both on their limits (a corner; nodes/nmpc/README.md, "Half turns"): reachable, blocked.
Measured: stuck at 52.5 s (15 s at rest after its last progress), in about 10 s of wall time.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mmpc.model.robot import cached_robot
from mmpc.model.scenarios import load_scenarios
from mmpc.nmpc import NmpcConfig
from mmpc.nmpc.closed_loop import KinematicPlant
from mmpc.paths import LAUNCH_DIR
from mmpc.planner.core import PlannerCore, PlannerStep, StateSnapshot
from mmpc.planner.params import PlannerParams
from mmpc.tools.progress_replay import planner_settings

pytestmark = pytest.mark.slow

T_MAX_S = 120.0                       # the bound: stuck must come before this (simulated)
JOINT_AT_LIMIT_RAD = 5e-3             # "on its limit": within this of the URDF's limit


def test_a_goal_blocked_by_a_joint_limit_corner_is_stuck_at_rest_with_every_constraint_kept():
    robot = cached_robot("paper")
    scenario = load_scenarios()[4]
    progress, convergence = planner_settings(LAUNCH_DIR / "default.yaml")  # the shipped settings
    nmpc = NmpcConfig(collision_avoidance=False, half_turn_seed=False, time_budget_s=None, rti_iteration_budget_s=None)
    params = replace(PlannerParams(), nmpc=nmpc, scenario=4, progress=progress, convergence=convergence)
    core = PlannerCore(params, robot=robot)
    plant = KinematicPlant(robot, scenario.initial_base_pose, scenario.initial_q)
    tau_ns = core.tau_ns
    lo, hi = np.asarray(robot.q_lower), np.asarray(robot.q_upper)
    box_lo, box_hi = np.asarray(nmpc.ee_box_lower_m), np.asarray(nmpc.ee_box_upper_m)
    H, omega_max, qdot_max = np.asarray(robot.H), float(robot.omega_max_rad_s), np.asarray(robot.qdot_max_rad_s)
    p_hist: list[np.ndarray] = []
    stuck = None
    for k in range(int(T_MAX_S * 1e9 / tau_ns)):
        m = plant.measure()
        # every constraint at the plant, every period: joint limits, box, (15e), U
        assert np.all(m.q >= lo - 1e-9) and np.all(m.q <= hi + 1e-9), (k, m.q)
        assert np.all(m.p_world_ee >= box_lo) and np.all(m.p_world_ee <= box_hi), (k, m.p_world_ee)
        assert robot.manipulability(m.q) >= nmpc.eps_manipulability, (k, robot.manipulability(m.q))
        p_hist.append(m.p_world_ee)
        step = core.step(StateSnapshot.from_pose(k * tau_ns, m.base_pose, m.q, m.p_world_ee, m.R_world_ee), k * tau_ns)
        assert isinstance(step, PlannerStep), step
        assert np.max(np.abs(H @ step.u)) <= omega_max * (1 + 1e-9) and np.all(np.abs(step.qdot) <= qdot_max * (1 + 1e-9))
        assert not step.converged, f"converged at {k * tau_ns * 1e-9:.2f} s: the goal was not blocked"
        kinds = [e.kind for e in step.progress_events]
        if "stuck" in kinds:
            stuck = step.progress_events[kinds.index("stuck")]
            break
        plant.step(step.u, step.qdot, params.tau_s)
    assert stuck is not None, f"no stuck event within {T_MAX_S} s; error {step.position_error_m * 1e3:.2f} mm"
    t_stuck_s = stuck.stamp_ns * 1e-9
    print(f"\nstuck at {t_stuck_s:.2f} s: {stuck.reason}; q {np.round(m.q, 4)}")
    # at rest, short of the goal, blocked on a joint limit
    window = np.array(p_hist[-int(progress.rest_window_s * 1e9 / tau_ns):])
    assert np.max(np.linalg.norm(window - window[-1], axis=1)) < progress.rest_position_m
    assert "at rest" in stuck.reason and stuck.reseed
    assert stuck.position_error_m > convergence.position_threshold_m or stuck.orientation_error > convergence.orientation_threshold
    at_limit = np.flatnonzero(np.minimum(m.q - lo, hi - m.q) < JOINT_AT_LIMIT_RAD)
    assert at_limit.size >= 2, f"not a joint-limit corner: q {m.q}"   # (q5, q6 measured)
