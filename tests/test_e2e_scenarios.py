"""The paper's scenarios through the whole multiprocess stack, in lockstep (slow).

One module fixture runs ``mmpc scenarios``' engine over three of launch_configs/scenario_1..8.yaml
(router, logger, planner, estimator, plant: each its own process) with the paper's OCP, i.e.
``collision_avoidance: false`` (the documented switch), then every scenario is checked on its
own log, read with rosbags (not the project's report module) as well as through the runner's
table: each converges, as in the paper, and the plant's contact count shows what that costs
(the arm passes through the chassis). The collision-aware default is tested in
tests/test_e2e_collisions.py.

The three are the ones that test different things (``SWEEP``); all eight are a benchmark, not a
test: ``mmpc scenarios --set nodes.planner.params.nmpc.collision_avoidance=false``, its table in
the README.
"""
from __future__ import annotations

import sys

import pytest

from helpers_e2e import (EXPECTED_TOPICS, final_errors, log_tail, plant_violation_episodes, read_log, stamp_ns,
                         time_ns)
from mmpc.model.scenarios import load_scenarios
from mmpc.tools.scenarios import requests_for, run_scenarios

pytestmark = pytest.mark.slow

TIME_LIMIT_S = 180.0  # simulated
POS_TOL_M, ORI_TOL = 1e-3, 1e-5  # the paper's thresholds, judged at the plant (ground truth)
PAPER_OCP = "nodes.planner.params.nmpc.collision_avoidance=false"
#: 1: a half turn about z (the half-turn seed) to a tool-up goal, the arm through the chassis;
#: 3: a quarter turn about y (tool horizontal), the shortest run (20 s); 7: the tool-up goal by
#: translation alone, q2 on its stop on the way (it parked 0.9 mm short before the OCP's joint
#: limits were backed off: NmpcConfig.joint_limit_margin_rad), the longest (147 s). 2, 4, 5, 6
#: and 8 are more of the same kinds: quarter and half turns about one axis.
SWEEP = (1, 3, 7)


@pytest.fixture(scope="module")
def eight(tmp_path_factory):
    out = tmp_path_factory.mktemp("scenarios")
    results = run_scenarios(requests_for(only=list(SWEEP)), out, mode="lockstep", time_limit_s=TIME_LIMIT_S,
                            pos_tol_m=POS_TOL_M, ori_tol=ORI_TOL, progress=sys.stdout,
                            extra_sets=[PAPER_OCP])
    return out, {r.name: r for r in results}


@pytest.mark.parametrize("scenario_id", SWEEP)
def test_scenario_converges(eight, scenario_id):
    _, results = eight
    r = results[f"scenario_{scenario_id}"]
    why = f"{r.name}: {r.stop}; launcher output:\n{log_tail(r.log)}"
    assert r.exit_code == 0, why
    # the run ended on the planner's word (its own half-threshold, 0.5 mm on its feedback), not the
    # time limit nor a give-up (scenario 7 once parked 0.9 mm short with q2 on PyBullet's stop:
    # NmpcConfig.joint_limit_margin_rad); judged below at the plant against the paper's 1 mm
    assert r.stop.startswith("converged"), why

    # the log, read independently: every topic of the stack, each with its type, each decodable
    log = read_log(r.mcap)
    assert {t: log["__types__"].get(t) for t in EXPECTED_TOPICS} == EXPECTED_TOPICS
    assert all(log[t] for t in EXPECTED_TOPICS), [t for t in EXPECTED_TOPICS if not log[t]]
    (description,) = log["/robot_description"]
    assert "<robot" in description[1].data

    # converged within the time limit: the plant's true end-effector pose against Table 1's reference
    reference = load_scenarios()[scenario_id].reference_pose_zyx
    e_p, e_theta = final_errors(log, reference)
    assert e_p < POS_TOL_M and e_theta < ORI_TOL, f"{r.name}: final |e_p| {e_p:.2e} m, E^theta {e_theta:.2e}"
    t_end_s = (stamp_ns(log["/ground_truth/ee_pose"][-1][1].header)) * 1e-9
    assert t_end_s <= TIME_LIMIT_S

    # no constraint of the paper violated at the plant (its monitor checks every physics step on
    # the true state); contacts are counted apart: the paper's OCP does not know the robot's body
    episodes = plant_violation_episodes(log)
    assert "violation.contact.episodes" in episodes, f"{r.name}: the plant checked no contacts: {episodes}"
    paper = {k: v for k, v in episodes.items() if not k.startswith("violation.contact")}
    assert paper and all(v == 0 for v in paper.values()), f"{r.name}: {episodes}"

    # lockstep: one state, one command, each command answering a joint state by its stamp
    js_stamps = [stamp_ns(m.header) for _, m in log["/joint_states"]]
    cmd_state_stamps = [time_ns(m.state_stamp) for _, m in log["/cmd"]]
    assert cmd_state_stamps == js_stamps[:len(cmd_state_stamps)] and len(js_stamps) - len(cmd_state_stamps) <= 1

    # the runner's table says the same (it reads the file through the report module)
    s = r.summary
    assert s["converged"] and s["settling_time_s"] <= t_end_s
    assert s["final_position_error_m"] == pytest.approx(e_p, abs=1e-12)
    assert s["final_orientation_error"] == pytest.approx(e_theta, abs=1e-12)
    assert s["constraint_violations"] == s["contact_episodes"] and s["solves"] == len(log["/solver_stats"])


def test_the_paper_ocp_passes_the_arm_through_the_chassis(eight):
    """Issue 13: without the collision rows the upper arm goes through the top plate on the way
    to the tool-up goals; the plant sees it (the check can fail)."""
    _, results = eight
    for sid in (1, 7):
        s = results[f"scenario_{sid}"].summary
        assert s["contact_episodes"] >= 1 and s["contacts_worst_mm"].get("base_link/wam_link3", 0.0) > 30.0, s


def test_the_table_and_the_figures_are_written(eight):
    out, results = eight
    for name in ("ee_path.png", "position_error.png", "orientation_error.png", "solve_time.png",
                 "summary.md", "summary.json", "scenarios.md", "scenarios.json"):
        assert (out / name).stat().st_size > 0, name
    table = (out / "scenarios.md").read_text()
    for r in results.values():
        assert f"| {r.name} " in table
    assert "| paper (Sec. 4)" in table and "| 61 " in table and "| 130 " in table and "| 23.9 " in table
