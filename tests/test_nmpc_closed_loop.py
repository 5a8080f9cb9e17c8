"""The eight Table 1 scenarios in the in-process closed loop with the fast backend and the
paper's settings: each converges within 180 s of simulated time (position error < 1 mm,
E^theta < 1e-5, staying there), the plant never sees a command outside U or a joint outside
its limits, and the end-effector never leaves its box by more than 0.1 mm."""
from __future__ import annotations

import numpy as np
import pytest

from mmpc.model.robot import RobotModel
from mmpc.model.scenarios import load_scenarios
from mmpc.nmpc import Nmpc, NmpcConfig
from mmpc.nmpc.closed_loop import KinematicPlant, integrate_base_pose, run_scenario

HOLD_S = 5.0


@pytest.fixture(scope="module")
def robot():
    return RobotModel.load("paper")


@pytest.fixture(scope="module")
def nmpc(robot):
    """The paper's settings, the fast backend. No time budget: a solve that overruns its budget on a
    loaded CI machine would change the trajectory, and this test is about the controller, not the
    machine (solve times are measured by `mmpc bench`). Without the collision rows (issue 13): the
    paper's eight convergences (with collisions: tests/test_nmpc_collision.py)."""
    return Nmpc(robot, NmpcConfig(collision_avoidance=False, time_budget_s=None, rti_iteration_budget_s=None))


@pytest.fixture(scope="module")
def scenarios():
    return load_scenarios()


def test_base_pose_integration_is_exact():
    """Against a fine Euler integration of eq. (1) for a held twist."""
    pose, u, tau = np.array([0.3, -1.2, 2.9]), np.array([0.07, -0.03, 0.17]), 0.15
    x = pose.copy()
    n = 100_000
    for _ in range(n):
        c, s = np.cos(x[2]), np.sin(x[2])
        x = x + (tau / n) * np.array([c * u[0] - s * u[1], s * u[0] + c * u[1], u[2]])
    np.testing.assert_allclose(integrate_base_pose(pose, u, tau), x, atol=1e-8)
    np.testing.assert_allclose(integrate_base_pose(pose, [0.05, 0.01, 0.0], tau),
                               pose + tau * np.array([0.05 * np.cos(2.9) - 0.01 * np.sin(2.9),
                                                      0.05 * np.sin(2.9) + 0.01 * np.cos(2.9), 0.0]), atol=1e-15)


def test_plant_measures_exact_forward_kinematics(robot, scenarios):
    s = scenarios[1]
    plant = KinematicPlant(robot, s.initial_base_pose, s.initial_q)
    m = plant.measure()
    np.testing.assert_allclose(m.p_world_ee, s.p_init, atol=1e-6)
    np.testing.assert_allclose(m.R_world_ee, s.R_init, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("number", range(1, 9))
def test_scenario_converges_within_180_s(nmpc, scenarios, number):
    r = run_scenario(scenarios[number], nmpc, t_max_s=180.0, hold_s=HOLD_S)
    s = r.summary()
    print(f"\nscenario {number}: settled at {r.settled_at_s} s, {s['steps']} solves, median "
          f"{s['solve_ms_median']:.2f} ms, max {s['solve_ms_max']:.2f} ms, iterations {s['iterations_mean']:.2f}, "
          f"failures {r.failures}, min det(JJ^T) {s['min_manipulability']:.2e}, max box violation "
          f"{r.max_box_violation_m:.1e} m")
    assert r.converged, f"scenario {number}: final errors {r.position_error_m[-1]:.2e} m, {r.orientation_error[-1]:.2e}"
    # staying there: inside the thresholds from settling to the end of the run (>= HOLD_S)
    assert r.t_s[-1] - r.settled_at_s >= HOLD_S - 1e-9
    assert r.max_u_violation <= 1e-9                  # every command the plant saw is in U
    assert r.max_joint_violation_rad <= 1e-9          # joints within their limits at the plant
    assert r.max_box_violation_m <= 1e-4              # the ee never leaves its box by > 0.1 mm
    # the singularity constraint (15e) holds at the plant too, up to the model's one-step error
    assert s["min_manipulability"] >= 0.9 * nmpc.config.eps_manipulability


def test_box_margin_keeps_the_plant_inside_the_box(robot, scenarios):
    """A reference below the box (z = 0.2 m < 0.4 m) drives the ee onto the floor of the box at
    speed. With the margin (the Euler model's worst one-step error) the plant stays inside;
    predicted exactly on the bound, the plant overshoots it (0.11 mm measured)."""
    from mmpc.model.pose import rot_zyx

    s = scenarios[1]
    p_ref, R_ref = np.array([0.0, 0.0, 0.2]), rot_zyx(0.0, 0.0, 2.5)
    lowest = {}
    for name, margin in (("margin", NmpcConfig().ee_box_margin_m), ("none", (0.0, 0.0, 0.0))):
        # (the floor's extra margin is for the realtime plant's drives; off here, to test the Euler one)
        nmpc = Nmpc(robot, NmpcConfig(collision_avoidance=False, time_budget_s=None, rti_iteration_budget_s=None,
                                      ee_box_margin_m=margin,
                                      ee_box_floor_margin_m=0.0))
        plant = KinematicPlant(robot, s.initial_base_pose, s.initial_q)
        z = []
        for _ in range(60):
            r = nmpc.solve(plant.measure(), (p_ref, R_ref))
            plant.step(r.u, r.qdot, 0.15)
            z.append(plant.ee_pose()[0][2])
        lowest[name] = min(z)
    print(f"\nlowest ee height with the margin {lowest['margin']:.6f} m, without {lowest['none']:.6f} m (floor 0.4 m)")
    assert lowest["margin"] >= 0.4 - 1e-9
    assert lowest["none"] < 0.4 - 1e-5
