"""Scenario 3 through the whole multiprocess loop: router, plant, estimator, planner, in lockstep.

The plant (PyBullet) publishes its measurements at each control instant k tau and waits for
the command answering them; the estimator turns them into ``robot_state``; the planner
answers. The run must converge, by the planner's own criterion (position error below 1 mm,
E^theta below 1e-5, held for its hold time), within 180 s of simulated time; every command
the plant received must lie in U, and the plant's ground truth must agree with the estimate
the planner converged on. (Scenario 3 of the paper's OCP converges in 20 s of simulated time;
scenario 1's 75 s through the stack are tests/test_e2e_scenarios.py's.)
"""
from __future__ import annotations

import numpy as np
import pytest

from mmpc.model.pose import orientation_error_metric, rot_from_quat
from mmpc.model.robot import cached_robot
from mmpc.model.scenarios import load_scenarios
from mmpc.msgs import codec

pytestmark = pytest.mark.slow

ROBOT = cached_robot("paper")
SIM_LIMIT_S = 180.0


def test_scenario_3_converges_through_the_multiprocess_loop(start_node, test_session):
    for t in ("events", "cmd", "solver_stats", "ground_truth/ee_pose"):
        test_session.subscribe(t)
    scenario = 3
    s = load_scenarios()[scenario]
    # the planner first: its solver is built before the plant's instant 0 (the plant waits for it)
    # the paper's OCP (with the collision rows 3 converges at 61 s: tests/test_e2e_collisions.py)
    start_node("planner", params={"scenario": scenario, "nmpc": {"collision_avoidance": False}}, timing="lockstep",
               ready_timeout_s=900.0)
    start_node("estimator", timing="lockstep")
    plant = start_node("plant", params={"scenario": scenario, "stop_after_s": SIM_LIMIT_S}, timing="lockstep")
    plant.expect_exit = None  # it may stop by itself at the time limit
    done = test_session.wait_for("events", 1800.0,
                                 lambda rx: rx.msg.data.split(" ", 1)[0] in ("converged", "finished"))
    assert done.msg.data.startswith("converged"), f"no convergence in {SIM_LIMIT_S} s of sim time: {done.msg.data}"
    fields = dict(kv.split("=", 1) for kv in done.msg.data.split()[1:])
    t_conv_s = float(fields["t"].rstrip("s"))
    assert float(fields["position_error_m"]) < 1e-3 and float(fields["orientation_error"]) < 1e-5

    stats = test_session.subscribe("solver_stats").drain()
    cmds = test_session.subscribe("cmd").drain()
    t0_ns = codec.time_to_ns(stats[0].msg.state_stamp)
    assert t_conv_s - t0_ns * 1e-9 <= SIM_LIMIT_S
    # a command (and its stats) for every control instant up to the convergence, none skipped
    assert min(len(cmds), len(stats)) >= max(2.0, t_conv_s / 0.15), \
        f"{len(cmds)} commands, {len(stats)} solver_stats for {t_conv_s:.2f} s of sim time"
    # every command in U (|H u| <= omega_max, |qdot| <= qdot_max), one per control instant
    for rx in cmds:
        omega = ROBOT.H @ np.asarray(rx.msg.base_twist, float)
        assert np.max(np.abs(omega)) <= ROBOT.omega_max_rad_s * (1 + 1e-9)
        assert np.all(np.abs(np.asarray(rx.msg.joint_velocities)) <= ROBOT.qdot_max_rad_s * (1 + 1e-9))
    stamps = [codec.time_to_ns(rx.msg.state_stamp) for rx in cmds]
    assert np.all(np.diff(stamps) == 150_000_000), "one command per control instant, none skipped"
    fallbacks = sum(1 for rx in stats if rx.msg.fallback != 0)
    # the ground truth at the convergence instant: the estimate converged on is the plant's pose
    t_conv_ns = round(t_conv_s * 1e9)
    truth = min(test_session.subscribe("ground_truth/ee_pose").drain(),
                key=lambda rx: abs(codec.time_to_ns(rx.msg.header.stamp) - t_conv_ns))
    pos, ori = truth.msg.pose.position, truth.msg.pose.orientation
    e_pos = float(np.linalg.norm(np.array([pos.x, pos.y, pos.z]) - s.p_ref))
    e_rot = orientation_error_metric(rot_from_quat([ori.x, ori.y, ori.z, ori.w]), s.R_ref)
    print(f"converged at t = {t_conv_s:.2f} s sim ({len(cmds)} commands, {fallbacks} fallbacks); "
          f"ground truth there: position error {e_pos * 1e3:.2f} mm, E^theta {e_rot:.2e}")
    assert e_pos < 0.01 and e_rot < 1e-4  # within the localisation error of the estimate (fixes: 1 cm std)
