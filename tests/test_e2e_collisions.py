"""Collision-free motion through the whole stack, in lockstep (slow; issues 13 and 18).

The shipped files avoid collisions (common.yaml: ``collision_avoidance: true``). The
reachability study (README, "Reachability") finds no contact-free pose for the tool-up goals
1, 2, 7 and 8 in either variant; the rest are reachable. Here: an unreachable goal ends at rest,
said so (``gave_up`` -> ``unreachable`` in the table) in bounded time, with no contact and no
violation at the plant; a reachable goal on the real robot's geometry (``pedestal.yaml``,
scenario 5) converges with no contact, in lockstep and in real time (no deadline missed); the
`paper` variant's scenario 3, whose upper arm rides the chassis row, converges (the rows' terminal
weight). Judged from the plant's ground truth and its monitor.
"""
from __future__ import annotations

import sys

import numpy as np
import pytest

from helpers_e2e import final_errors, log_tail, plant_violation_episodes, read_log
from mmpc.model.scenarios import load_scenarios
from mmpc.paths import LAUNCH_DIR
from mmpc.tools.scenarios import RunRequest, run_scenarios

pytestmark = pytest.mark.slow


def _run(tmp_path, name: str, path, mode: str = "lockstep"):
    (r,) = run_scenarios([RunRequest(name, path)], tmp_path, mode=mode, time_limit_s=180.0,
                         figures=False, progress=sys.stdout)
    assert r.exit_code == 0, log_tail(r.log)
    return r, read_log(r.mcap)


def _no_violation(r, log) -> None:
    episodes = plant_violation_episodes(log)
    assert "violation.contact.episodes" in episodes, episodes      # the plant did check contacts
    assert all(v == 0 for v in episodes.values()), f"{r.name}: {episodes}"
    assert r.summary["contact_episodes"] == 0 and r.summary["constraint_violations"] == 0, r.summary


def test_an_unreachable_table1_goal_ends_at_rest_said_so_with_no_contact(tmp_path):
    r, log = _run(tmp_path, "scenario_1", LAUNCH_DIR / "scenario_1.yaml")
    assert r.stop.startswith("gave up"), f"{r.stop}\n{log_tail(r.log)}"
    assert r.outcome == "unreachable", r.summary
    _no_violation(r, log)
    # bounded: stuck after 15 s without progress, a 15 s recovery, then the planner gives up
    t_end_s = log["/ground_truth/ee_pose"][-1][1].header.stamp.sec
    assert t_end_s < 120, t_end_s
    # at rest at the end: the last second of joint speeds, arm and wheels
    js = [m for _, m in log["/joint_states"]]
    tail = np.array([m.velocity for m in js[-10:]])
    assert np.max(np.abs(tail)) < 0.01, tail
    e_p, _ = final_errors(log, load_scenarios()[1].reference_pose_zyx)
    assert e_p > 0.1   # honestly short: the tool-up goal at z = 0.5 m needs the arm through the plate


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_reachable_goal_on_the_real_robot_converges_with_no_contact(tmp_path, mode):
    r, log = _run(tmp_path, "pedestal_5", LAUNCH_DIR / "pedestal.yaml", mode)
    assert r.stop.startswith("converged"), f"{r.stop}\n{log_tail(r.log)}"
    e_p, e_theta = final_errors(log, load_scenarios(variant="pedestal")[5].reference_pose_zyx)
    assert e_p < 1e-3 and e_theta < 1e-5, (e_p, e_theta)
    _no_violation(r, log)
    if mode == "realtime":
        assert r.summary["deadline_misses"] == 0, r.summary


def test_paper_scenario_3_converges_along_the_chassis_row_with_no_contact(tmp_path):
    """The `paper` variant's scenario 3 (the upper arm's sphere rides the chassis row): with the
    collision rows' terminal weight (NmpcConfig: S_p = 50) it converges well within 180 s; with the
    paper's S_p = 2 it ended 2.5 mm short at 180 s (nodes/nmpc/README.md, "The rule")."""
    r, log = _run(tmp_path, "scenario_3", LAUNCH_DIR / "scenario_3.yaml")
    assert r.stop.startswith("converged"), f"{r.stop}\n{log_tail(r.log)}"
    e_p, e_theta = final_errors(log, load_scenarios()[3].reference_pose_zyx)
    assert e_p < 1e-3 and e_theta < 1e-5, (e_p, e_theta)
    assert r.summary["settling_time_s"] < 120.0, r.summary   # 53.3 s measured
    _no_violation(r, log)
