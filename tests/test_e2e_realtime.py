"""Real-time runs through the whole stack: every solve within tau, converged (slow).

``launch_configs/realtime.yaml`` (scenario 1 as shipped) on scenario 3, with the paper's OCP
(``collision_avoidance: false``): a real-time run lasts its simulated time, and 3 converges in
20 s where 1 takes 75 s (1 in real time is a benchmark: ``mmpc scenarios --only 1 --mode
realtime``); the collision-aware stack in real time is tested on a reachable goal in
tests/test_e2e_collisions.py.

The plant paces physics to the wall clock and the planner answers each state as it comes, so
here (unlike lockstep) the solver's latency acts on the robot. Deadline misses are the
planner's own count (solve time above its budget, tau = 0.15 s), as recorded in solver_stats.
"""
from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from mcap.reader import make_reader

from helpers_e2e import final_errors, log_tail, read_log
from mmpc.model.scenarios import load_scenarios
from mmpc.nmpc.backends import Status
from mmpc.paths import LAUNCH_DIR
from mmpc.tools.scenarios import RunRequest, run_scenarios

pytestmark = pytest.mark.slow


def test_realtime_run_meets_every_deadline_and_converges(tmp_path):
    (r,) = run_scenarios([RunRequest("realtime", LAUNCH_DIR / "realtime.yaml")], tmp_path, figures=False,
                         progress=sys.stdout, extra_sets=["scenario=3", "nodes.planner.params.nmpc.collision_avoidance=false"])
    assert r.timing == "realtime" and r.exit_code == 0, log_tail(r.log)
    assert r.stop.startswith("converged"), log_tail(r.log)
    with open(r.mcap, "rb") as f:
        run_meta = next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "mmpc.run")
    assert run_meta["timing"] == "realtime" and json.loads(run_meta["scenario_json"])["id"] == 3

    log = read_log(r.mcap)
    stats = [m for _, m in log["/solver_stats"]]
    assert stats and max(m.deadline_misses for m in stats) == 0
    assert r.summary["deadline_misses"] == 0
    # a fallback may answer only where the NMPC refused a budget-cut iterate that would have taken
    # det(J J^T) below eps (Status.SINGULAR_STEP: a safety check, not a missed deadline)
    assert all(m.status in (Status.SOLVED, Status.SINGULAR_STEP) for m in stats), \
        [(m.status, m.status_text) for m in stats if m.status != Status.SOLVED]
    e_p, e_theta = final_errors(log, load_scenarios()[3].reference_pose_zyx)
    assert e_p < 1e-3 and e_theta < 1e-5 and r.summary["converged"]


def test_fast_launch_file_converges_in_real_time_at_its_period(tmp_path):
    """launch_configs/fast.yaml (tau 0.075 s, N = 20) on scenario 3 of the paper's OCP, in real time:
    converged on the plant's true state, every command from a solve at the file's period. Its
    deadline misses depend on the machine's load and are reported (README), not asserted."""
    (r,) = run_scenarios([RunRequest("fast", LAUNCH_DIR / "fast.yaml")], tmp_path, figures=False, progress=sys.stdout,
                         extra_sets=["scenario=3", "nodes.planner.params.nmpc.collision_avoidance=false"])
    assert r.timing == "realtime" and r.exit_code == 0, log_tail(r.log)
    assert r.stop.startswith("converged"), log_tail(r.log)
    log = read_log(r.mcap)
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in log["/solver_stats"]]
    assert len(stamps) > 100 and abs(float(np.median(np.diff(stamps))) - 0.075) < 5e-3   # 13.3 Hz, not 6.7 Hz
    e_p, e_theta = final_errors(log, load_scenarios()[3].reference_pose_zyx)
    assert e_p < 1e-3 and e_theta < 1e-5 and r.summary["converged"]
