"""Trajectory tracking through the whole stack in lockstep (slow, issue 17).

1. ``launch_configs/track_circle.yaml`` as shipped (the preview): the log holds the trajectory
   (``trajectory/active``, the ``trajectory_started`` event); the plant's ground truth follows it
   within a few mm on the second turn, computed here with rosbags and np.interp alone, and the
   report's tracking table (mmpc.tools.tracking) says the same.
2. A trajectory sent on the ``trajectory`` topic (nav_msgs/Path, relative stamps) to a stack of
   ``track_line.yaml`` with its own trajectory left out (the line's 100 s are for ``mmpc bench
   --track``), holding the start: one leaving the box is refused (``trajectory_rejected``, the reason),
   a short line is taken (``trajectory ... goal=1``) and the planner converges on its end.
"""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from helpers_e2e import launch_argv, log_tail, read_log, running, stamp_ns
from mmpc.model.pose import rot_zyx
from mmpc.msgs.trajectory import path_msg
from mmpc.runtime.testing import TestSession
from mmpc.tools.report import write_report
from mmpc.tools.tracking import tracking_summary

pytestmark = pytest.mark.slow

P0 = np.array([0.7023, 0.0, 0.6632])      # the tracking files' start (tool down)


def _launch(out, name, sets: dict, launch_file: str = "track_circle.yaml"):
    mcap, log = out / f"{name}.mcap", out / f"{name}.log"
    endpoint, argv = launch_argv(launch_file, {"nodes.logger.params.out": json.dumps(str(mcap)), **sets})
    return endpoint, mcap, log, argv


def test_the_circle_is_tracked_and_the_report_says_so(tmp_path):
    _, mcap, log, argv = _launch(tmp_path, "circle", {})
    with open(log, "w") as f:
        rc = subprocess.run(argv, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, timeout=400).returncode
    assert rc == 0, log_tail(log)
    data = read_log(mcap)
    started = [m.data for _, m in data["/events"] if m.data.startswith("trajectory_started ")]
    assert len(started) == 1 and "period_s=20 passes=2 preview=true" in started[0], started
    t0_ns = int(started[0].split("t0_ns=")[1].split()[0])
    path = [m for _, m in data["/trajectory/active"] if len(m.poses)][-1]
    t_ref = np.array([stamp_ns(ps.header) for ps in path.poses], float)
    P_ref = np.array([[ps.pose.position.x, ps.pose.position.y, ps.pose.position.z] for ps in path.poses])
    np.testing.assert_allclose(P_ref[0], P0, atol=1e-9)
    assert t_ref[0] == t0_ns and (t_ref[-1] - t0_ns) * 1e-9 == pytest.approx(40.0)
    e = []
    for _, m in data["/ground_truth/ee_pose"]:
        t = stamp_ns(m.header)
        if t0_ns + 20e9 <= t <= t0_ns + 40e9:                          # the second turn
            p_r = np.array([np.interp(t, t_ref, P_ref[:, i]) for i in range(3)])
            p = m.pose.position
            e.append(np.linalg.norm(np.array([p.x, p.y, p.z]) - p_r))
    e = np.array(e)
    assert len(e) > 1000
    rms = float(np.sqrt(np.mean(e ** 2)))
    assert rms < 3e-3 and e.max() < 1e-2, (rms, e.max())              # measured: 1.2 mm RMS, 5.6 mm max
    s = tracking_summary(mcap)
    assert s is not None and s.preview is True and s.passes == 2
    assert s.rms_position_error_m == pytest.approx(rms, abs=1e-4)
    assert s.rms_orientation_error < 1e-5 and s.fallbacks == 0
    write_report([mcap], tmp_path / "report")
    assert "Trajectory tracking" in (tmp_path / "report" / "summary.md").read_text()


def test_a_trajectory_on_the_topic_is_checked_taken_and_reached(tmp_path):
    endpoint, mcap, log, argv = _launch(tmp_path, "topic", {"nodes.planner.params.trajectory": "null", "stop_on_event": "[]",
                                                             "nodes.plant.params.stop_after_s": "120.0"}, "track_line.yaml")
    R = rot_zyx(0.0, np.pi, 0.0)
    t = np.array([0.0, 4.0, 8.0]) * 1e9                               # relative: from the next instant
    line = P0 + np.outer([0.0, 0.5, 1.0], [0.0, 0.2, 0.0])             # 0.2 m to the left in 8 s
    too_high = P0 + np.outer([0.0, 0.5, 1.0], [0.0, 0.0, 0.9])         # up to z = 1.56 m: out of the box
    with running(argv, log), TestSession(endpoint, "mm0") as session:
        session.subscribe("events")
        session.wait_for_node("planner", timeout=120.0)
        session.wait_for("events", 120.0, lambda rx: rx.msg.data.startswith("goal "))
        session.publish("trajectory", path_msg(t.astype(np.int64), too_high, [R] * 3))
        rejected = session.wait_for("events", 60.0, lambda rx: rx.msg.data.startswith("trajectory_rejected "))
        session.publish("trajectory", path_msg(t.astype(np.int64), line, [R] * 3))
        taken = session.wait_for("events", 60.0, lambda rx: rx.msg.data.startswith("trajectory ")
                                 and rx.msg.data.endswith("goal=1"))
        session.wait_for("events", 200.0, lambda rx: rx.msg.data.startswith("converged ")
                         and rx.msg.data.endswith("goal=1"))
    assert "leaves the OCP's end-effector box" in rejected.msg.data and "z=1.4" in rejected.msg.data, rejected.msg.data
    assert "3 waypoints, cubic, 8 s x 1" in taken.msg.data
    data = read_log(mcap)
    p = data["/ground_truth/ee_pose"][-1][1].pose.position
    assert np.linalg.norm(np.array([p.x, p.y, p.z]) - line[-1]) < 1e-3, log_tail(log)
