"""Two hosts in network namespaces, the shipped multi-host launch files, and a cut link.

Namespace A (198.18.0.1) runs ``launch_configs/multihost/robot.yaml`` (router, plant,
estimator, logger), namespace B (198.18.0.2) runs ``launch_configs/multihost/planner.yaml``
(the planner), everything over TLS with mutual authentication and the router's ACL, with
certificates made here by ``mmpc certs``. A recording probe in A writes what it receives to
a file the test reads. The test checks that the pair converges a scenario, that a peer of B
with a valid certificate of the wrong identity cannot command the robot, and that a link
taken down mid-motion stops the robot within 2 tau (the plant's watchdog) and that the loop
recovers when it comes back, discarding what was queued during the cut.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from helpers_faults import (LOOSE_CONVERGENCE, SHORT_SCENARIO, FileRecorder, first_stop_after, fmt_s, last_before,
                            report_line, speed_violations, stopped, values, within_limits)
from helpers_netns import ADDR_A, NetnsPair, probe_argv
from mmpc.model.robot import RobotModel
from mmpc.msgs import codec
from mmpc.nmpc.config import NmpcConfig
from mmpc.paths import LAUNCH_DIR
from mmpc.runtime import security
from mmpc.runtime.inputs import REASONS
from mmpc.runtime.testing import mmpc_command

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(shutil.which("openssl") is None, reason="the openssl command is not installed")]

ENDPOINT = f"tls/{ADDR_A}:7447"
TAU_NS = round(NmpcConfig.tau_s * 1e9)
WATCHDOG_NS = 2 * TAU_NS
STOPPING_NS = 100_000_000  # braking after the watchdog's zero command (see test_faults_process)
SAMPLE_NS = 10_000_000
STALE_NS = WATCHDOG_NS + 50_000_000
CUT_S = 3.0  # shorter than zenoh's lease (10 s): the session survives and TCP delivers the backlog
RECORDED = ["cmd", "joint_states", "events", "diagnostics", "robot_state"]


def _wait_listening(net: NetnsPair, proc, log: Path, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while "LISTEN" not in net.a.run(["ss", "-Htln", "sport = :7447"]).stdout:
        assert proc.poll() is None, log.read_text()[-3000:]
        assert time.monotonic() < deadline, "the robot's router did not listen"
        time.sleep(0.1)


def test_two_hosts_converge_over_mtls_and_a_cut_link_stops_the_robot(tmp_path):
    net = NetnsPair.create()
    robot = "mh" + tmp_path.name[-6:].replace("_", "").replace("-", "")[:6]
    pki = tmp_path / "pki"
    done = subprocess.run(mmpc_command("certs", str(pki), "--router-address", ADDR_A, "--days", "2"),
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    common = ["--set", f"security.certs_dir={pki}", "--set", f"robot={robot}", "--set", "duration_s=170",
              "--set", f"scenario={json.dumps(SHORT_SCENARIO)}"]
    robot_log, planner_log = tmp_path / "robot.log", tmp_path / "planner.log"
    rec_file = tmp_path / "rec.jsonl"
    try:
        robot_side = net.a.popen(mmpc_command("launch", str(LAUNCH_DIR / "multihost" / "robot.yaml"), *common,
                                              "--set", f"nodes.logger.params.out={tmp_path / 'run.mcap'}"),
                                 log_path=robot_log)
        _wait_listening(net, robot_side, robot_log)
        operator = security.config_file_for(pki, "operator", robot)
        net.a.popen(probe_argv("record", "--config", operator, "--connect", ENDPOINT, "--robot", robot,
                               "--topics", ",".join(RECORDED), "--out", str(rec_file), "--for-s", "170"),
                    log_path=tmp_path / "recorder.log")
        planner_side = net.b.popen(mmpc_command("launch", str(LAUNCH_DIR / "multihost" / "planner.yaml"), *common,
                                                "--set", f"nodes.planner.params.convergence={json.dumps(LOOSE_CONVERGENCE)}",
                                                "--set", "stop_on_event=[]"),
                                   log_path=planner_log)
        rec = FileRecorder(rec_file, RECORDED)
        alive = lambda: robot_side.poll() is None and planner_side.poll() is None  # noqa: E731
        rec.until(lambda: len(rec["cmd"]) >= 15 and rec.moving(), 150, "the robot under way across hosts", alive)

        # a peer of B with a valid certificate of another identity tries to command the robot
        impostor_conf = security.config_file_for(pki, "estimator", robot)
        imp = net.b.run(probe_argv("put", "--config", impostor_conf, "--connect", ENDPOINT,
                                   "--key", f"mmpc/{robot}/cmd", "--tag", "impostor", "--for-s", "1.0"))
        assert imp.returncode == 0 and "sent" in imp.stdout, imp.stdout + imp.stderr

        # the link goes down mid-motion, and comes back
        rec.until(lambda: rec.moving(), 30, "motion again", alive)
        t_cut = time.time_ns()
        net.cut()
        try:
            rec.run_for(CUT_S)
        finally:
            net.restore()
        t_restore = time.time_ns()
        rec.until(lambda: any(c.arrival_ns > t_restore for c in rec["cmd"]), 60, "commands after the link is back", alive)
        rec.until(lambda: bool(rec.events("converged")), 120, "convergence after the cut", alive)
        rec.run_for(0.5)
    finally:
        net.destroy()
        robot_out = robot_log.read_text(errors="replace") if robot_log.exists() else ""
        planner_out = planner_log.read_text(errors="replace") if planner_log.exists() else ""
    answers = lambda c: codec.time_to_ns(c.msg.state_stamp)  # noqa: E731

    # the impostor's samples never reached the plant: its input checks saw nothing odd on cmd
    plant_inputs = values(rec.statuses("plant: inputs")[-1][1])
    odd = {k: v for k, v in plant_inputs.items() if k.split("/")[0] == "cmd" and k.rsplit("/", 1)[1] in REASONS}
    assert odd == {}, odd

    # the cut: the robot stops within 2 tau of the last command (on the plant's clock)
    last_cmd = last_before(rec["cmd"], t_restore)
    after = [c for c in rec["cmd"] if c.arrival_ns > t_restore]
    t0 = rec.plant_time_at(last_cmd.arrival_ns)
    stop = first_stop_after(rec["joint_states"], t0, rec.plant_time_at(after[0].arrival_ns))
    assert last_cmd.arrival_ns > t_cut - TAU_NS, "commands had stopped before the cut"
    assert stop is not None and stop - t0 <= WATCHDOG_NS + STOPPING_NS + SAMPLE_NS, fmt_s(None if stop is None else stop - t0)
    # what was queued during the cut arrives stale and is refused; nothing moves the robot before
    # the first fresh command
    stale = [c for c in after if c.arrival_ns - answers(c) > STALE_NS]
    drives = values(rec.statuses("plant: drives")[-1][1])
    refused = sum(int(drives.get(k, 0)) for k in ("commands.rejected.too_old", "commands.rejected.stale"))
    assert len(stale) <= refused, (len(stale), refused)
    stale_ids = {id(c) for c in stale}
    fresh = next(c for c in after if id(c) not in stale_ids)
    until = rec.plant_time_at(fresh.arrival_ns)
    assert all(stopped(s.msg) for s in rec["joint_states"] if stop <= s.stamp_ns < until)
    # no limit crossed, and the pair converged (the planner's own check; plant's monitor agrees)
    model = RobotModel.load()
    assert within_limits(rec["joint_states"], model.q_lower, model.q_upper) == []
    assert speed_violations(rec["joint_states"], model.qdot_max_rad_s) == []
    constraints = [st for _, st in rec.statuses("plant: constraints")]
    assert constraints and constraints[-1].message == "within limits", values(constraints[-1])
    assert rec.events("converged"), planner_out[-3000:]
    for out in (robot_out, planner_out):  # each launcher's last line: every node ended cleanly
        assert out.rstrip().splitlines()[-1].endswith("exit code 0"), out[-3000:]
    report_line(f"link cut between hosts {CUT_S:g} s", stop_after_last_cmd=fmt_s(stop - t0),
                stale_commands_after_restore=len(stale), refused_by_plant=refused,
                fresh_command_after_restore=fmt_s(fresh.arrival_ns - t_restore),
                converged_after_restore=fmt_s(rec.events("converged")[-1].arrival_ns - t_restore))
