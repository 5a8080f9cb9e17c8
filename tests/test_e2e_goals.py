"""Goals through the whole stack in lockstep (slow): a custom first goal (scenario 3's launch file
with the planner's goal overridden, the issue's case), then ``mmpc goal`` against the running
stack (a mid-run goal change that converges: exit 0; an out-of-box goal: exit 1 with the
planner's reason; malformed input: exit 2, one line), then the report on the log: each goal
judged on its own, against the plant's ground truth, with the errors computed here (rosbags).
"""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from helpers_e2e import launch_argv, log_tail, read_log, rot_from_quaternion, rot_zyx, running
from mmpc.runtime.processes import mmpc_command
from mmpc.runtime.testing import TestSession
from mmpc.tools.report import load_run, summarize

pytestmark = pytest.mark.slow

GOAL_A = [0.12, 0.988, 0.893, 0.0, np.pi / 2, 0.0]  # the first goal, given in the launch file
GOAL_B = [0.32, 0.888, 0.893, 0.0, np.pi / 2, 0.0]  # the second, sent with `mmpc goal` once A converged


def _errors(msg, pose) -> tuple[float, float]:
    p, q = msg.pose.position, msg.pose.orientation
    R = rot_from_quaternion(q.x, q.y, q.z, q.w)
    return (float(np.linalg.norm(np.array([p.x, p.y, p.z]) - np.array(pose[:3]))),
            float(3.0 - np.trace(R @ rot_zyx(*pose[3:]).T)))


@pytest.fixture(scope="module")
def stack_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("goals")
    mcap, log = out / "goals.mcap", out / "goals.log"
    endpoint, argv = launch_argv("scenario_3.yaml", {
        "stop_on_event": "[]", "nodes.logger.params.out": json.dumps(str(mcap)), "nodes.plant.params.stop_after_s": "400.0",
        "nodes.planner.params.goal.p_world_m": json.dumps(GOAL_A[:3]),
        "nodes.planner.params.goal.zyx_rad": json.dumps(GOAL_A[3:])})
    results = {}
    with running(argv, log):
        with TestSession(endpoint, "mm0") as session:
            session.subscribe("events")
            session.wait_for("events", 240.0, lambda rx: rx.msg.data.startswith("converged ")
                             and rx.msg.data.endswith("goal=0"))
        goal = lambda *a, timeout=240: subprocess.run(  # noqa: E731
            mmpc_command("goal", "--connect", endpoint, *a), capture_output=True, text=True, timeout=timeout)
        results["B"] = goal("--timeout-s", "200", "--", *[repr(float(v)) for v in GOAL_B])
        results["box"] = goal("--timeout-s", "30", "--", "0.3", "0.9", "1.6", "0", "0", "0")
        results["bad"] = goal("--", "0.3", "0.9", "oops", "0", "0", "0", timeout=60)
    return mcap, log, results


def test_mmpc_goal_converges_refuses_and_rejects_bad_input(stack_run):
    _, log, r = stack_run
    b, box, bad = r["B"], r["box"], r["bad"]
    assert b.returncode == 0, f"{b.stdout}\n{b.stderr}\n{log_tail(log)}"
    assert "accepted by the planner as goal 1" in b.stdout and "converged:" in b.stdout and "e_p=" in b.stdout
    assert box.returncode == 1, f"{box.stdout}\n{box.stderr}"
    assert "REJECTED" in box.stdout and "z=1.6 m not in" in box.stdout  # the planner's reason
    assert bad.returncode == 2 and bad.stdout == "" and len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def test_each_goal_is_reported_against_its_own_ground_truth(stack_run):
    mcap, log, _ = stack_run
    s = summarize(load_run(mcap))
    assert len(s.goals) == 2, f"{s.goals}\n{log_tail(log)}"
    # computed here, from the log read by rosbags: the last ground-truth sample before goal B came
    # into force (log order), and the last of the run
    msgs = read_log(mcap)
    t_b_ns = msgs["/goal/active"][1][0]
    before = [m for t, m in msgs["/ground_truth/ee_pose"] if t < t_b_ns][-1]
    last = msgs["/ground_truth/ee_pose"][-1][1]
    for g, pose, sample in ((s.goals[0], GOAL_A, before), (s.goals[1], GOAL_B, last)):
        e_p, e_th = _errors(sample, pose)
        assert g["converged"], g
        assert g["p_world_m"] == pytest.approx(pose[:3], abs=1e-9)
        assert g["final_position_error_m"] == pytest.approx(e_p, abs=1e-4)
        assert g["final_orientation_error"] == pytest.approx(e_th, abs=1e-8)
        assert e_p < 1e-3 and e_th < 1e-5
    assert s.goals[1]["start_s"] > s.goals[0]["settling_time_s"] > 0
    assert s.converged and s.reference_source == "goal/active"
