"""Process faults of the running stack: a node killed, a node frozen, the logger killed.

Each test runs ``mmpc launch`` on the shipped ``launch_configs/realtime.yaml`` (realtime: the
faults happen on the wall clock, as in the field; its restart policies are the ones under
test, not overrides: only the scenario, the convergence thresholds, the stop event and the
logger, off but in the logger's own test, are the test's) with a recorder beside it, injects the fault, and checks what an engineer
responsible for the robot's safety expects: the robot comes to a stop on its own, crosses
no joint or workspace limit while stopping, and the loop recovers when the node is back.
Each test prints a ``FAULT-TABLE`` line with the measured times (``pytest -s``; or set
``MMPC_FAULT_TABLE=file`` to collect them).
"""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from helpers_faults import (LOOSE_CONVERGENCE, Stack, ee_box_violations, first_stop_after, fmt_s, last_before,
                            report_line, speed_violations, stopped, values, within_limits)
from mmpc.model.robot import RobotModel
from mmpc.msgs import codec
from mmpc.nmpc.config import NmpcConfig
from mmpc.paths import LAUNCH_DIR
from mmpc.plant.params import PlantParams
from mmpc.runtime.launch_file import load_launch_file

pytestmark = pytest.mark.slow

TAU_NS = round(NmpcConfig.tau_s * 1e9)
WATCHDOG_NS = 2 * TAU_NS  # the plant's default (PlantParams.watchdog_s = None -> 2 tau)
#: After the watchdog commands zero, the drives need a moment to brake: the base's traction
#: limit (0.4 g) stops 0.3 m/s in ~0.08 s; the arm's velocity servos stop at once. Allowed:
STOPPING_NS = 100_000_000
#: A joint state can be this late: one sample period of the plant's stream (80 Hz: 12.5 ms).
SAMPLE_NS = round(1e9 / PlantParams().joint_state_rate_hz)
RECORDED = ["cmd", "joint_states", "events", "diagnostics", "ground_truth/ee_pose", "robot_state", "solver_stats"]


@pytest.fixture
def robot_model():
    return RobotModel.load()


SHIPPED = LAUNCH_DIR / "realtime.yaml"


def _stack(tmp_path, robot, **nodes) -> Stack:
    """The shipped realtime file with the test's short scenario (helpers_faults), loose convergence
    and no stop event (the test ends the run); no logger (the recorder is the test's record, and
    a fifth process on the 2-core machine makes realtime deadlines a matter of load) unless
    ``nodes`` has one; ``nodes`` adds to that."""
    spec = {"logger": {"enabled": False}, "plant": {"after": ["planner", "estimator"]}, "estimator": {"after": []},
            "planner": {"after": [], "params": {"convergence": LOOSE_CONVERGENCE}}}
    if "logger" in nodes:
        spec.update(logger={"enabled": True}, plant={}, estimator={}, planner={"params": spec["planner"]["params"]})
    for name, entry in nodes.items():
        spec[name] = {**spec.get(name, {}), **entry}
    assert not any("restart" in k for entry in spec.values() for k in entry), "the shipped file's policy is under test"
    return Stack.start(tmp_path, robot, spec, extra={"include": str(SHIPPED), "duration_s": 170, "stop_on_event": []})


def _restart_policy(stack: Stack, instance: str) -> tuple[str, int]:
    """(restart, max_restarts) of a node in the launch file the stack ran (i.e. the shipped one's)."""
    entry = next(n.entry for n in load_launch_file(stack.path).nodes if n.name == instance)
    return entry.restart, entry.max_restarts


def _check_safe(rec, model) -> None:
    """No joint, speed or end-effector-box limit crossed in the whole run (faults included)."""
    js, ee = rec["joint_states"], rec["ground_truth/ee_pose"]
    assert js and ee
    assert within_limits(js, model.q_lower, model.q_upper) == []
    assert speed_violations(js, model.qdot_max_rad_s) == []
    assert ee_box_violations(ee, NmpcConfig.ee_box_lower_m, NmpcConfig.ee_box_upper_m) == []


def _plant_constraints_ok(rec) -> None:
    last = [st for _, st in rec.statuses("plant: constraints")]
    assert last, "no constraints status from the plant"
    assert last[-1].message == "within limits", values(last[-1])


def _wait_motion(rec, stack, n_cmd: int = 15) -> None:
    rec.until(lambda: len(rec["cmd"]) >= n_cmd and rec.moving(), 150, "the robot under way", stack.alive)


def _stop_window(rec, last_cmd, resumed):
    """(stop, stop - last command) on the plant's clock: from the plant's time when the last
    command arrived to the first joint state from which the robot stays stopped until the
    next command arrives (None, None if it did not stay stopped)."""
    t0 = rec.plant_time_at(last_cmd.arrival_ns)
    stop = first_stop_after(rec["joint_states"], t0, rec.plant_time_at(resumed.arrival_ns))
    return stop, (None if stop is None else stop - t0)


def test_planner_killed_mid_motion_robot_stops_and_the_restart_converges(tmp_path, robot_name, robot_model):
    stack = _stack(tmp_path, robot_name)
    assert _restart_policy(stack, "planner")[0] == "on-failure"  # from launch_configs/common.yaml
    try:
        rec = stack.recorder(RECORDED)
        _wait_motion(rec, stack)
        old_gid = rec["cmd"][-1].gid
        pid = stack.pid("planner")
        t_kill = time.time_ns()
        os.kill(pid, signal.SIGKILL)
        rec.until(lambda: any(s.gid != old_gid for s in rec["cmd"]), 60, "commands of the restarted planner", stack.alive)
        rec.until(lambda: bool(rec.events("converged")), 150, "convergence after the restart", stack.alive)
    finally:
        code = stack.stop()
    output = stack.output()
    last_old = [s for s in rec["cmd"] if s.gid == old_gid][-1]
    resumed = next(s for s in rec["cmd"] if s.gid != old_gid)
    stop, to_stop = _stop_window(rec, last_old, resumed)
    assert stop is not None, "the robot did not stay stopped while the planner was down"
    assert to_stop <= WATCHDOG_NS + STOPPING_NS + SAMPLE_NS, fmt_s(to_stop)
    # it was moving at the last command, so the stop is the watchdog's doing
    moving_then = last_before(rec["joint_states"], last_old.arrival_ns)
    assert moving_then is not None and not stopped(moving_then.msg)
    assert any(s.arrival_ns > t_kill for s in rec.events("watchdog"))
    _check_safe(rec, robot_model)
    _plant_constraints_ok(rec)
    assert "restart" in output and code == 0, output[-3000:]
    report_line("planner SIGKILL", stop_after_last_cmd=fmt_s(to_stop),
                recovery_after_kill=fmt_s(resumed.arrival_ns - t_kill),
                converged_after_kill=fmt_s(rec.events("converged")[-1].arrival_ns - t_kill))


def test_estimator_killed_planner_stops_commanding_and_says_so(tmp_path, robot_name, robot_model):
    # restarted after 1 s (the shipped restart_backoff_s): long enough for the planner to notice
    stack = _stack(tmp_path, robot_name)
    assert _restart_policy(stack, "estimator")[0] == "on-failure"
    try:
        rec = stack.recorder(RECORDED)
        _wait_motion(rec, stack)
        old_state_gid = rec["robot_state"][-1].gid
        pid = stack.pid("estimator")
        t_kill = time.time_ns()
        os.kill(pid, signal.SIGKILL)
        rec.until(lambda: any(s.gid != old_state_gid for s in rec["robot_state"]), 60, "the restarted estimator",
                  stack.alive)
        t_back = next(s for s in rec["robot_state"] if s.gid != old_state_gid).arrival_ns
        rec.until(lambda: any(s.arrival_ns > t_back for s in rec["cmd"]), 30, "commands again", stack.alive)
        rec.until(lambda: bool(rec.events("converged")), 150, "convergence after the restart", stack.alive)
    finally:
        code = stack.stop()
    last_state = [s for s in rec["robot_state"] if s.gid == old_state_gid][-1]
    answers = lambda c: codec.time_to_ns(c.msg.state_stamp)  # noqa: E731  the state a command answers
    # the last command answering the dead estimator's states, the first answering the new one's
    last_cmd = [c for c in rec["cmd"] if answers(c) <= last_state.stamp_ns][-1]
    resumed = next(c for c in rec["cmd"] if answers(c) > last_state.stamp_ns)
    # the planner acted on no state older than its limit (2 tau) when it sent a command
    assert all(c.stamp_ns - answers(c) <= WATCHDOG_NS for c in rec["cmd"])
    # ... and says so on diagnostics while it waits
    said = [st for t, st in rec.statuses("planner: state") if t > t_kill and "no command sent" in st.message]
    assert said, [st.message for _, st in rec.statuses("planner: state")][-5:]
    stop, to_stop = _stop_window(rec, last_cmd, resumed)
    assert stop is not None and to_stop <= WATCHDOG_NS + STOPPING_NS + SAMPLE_NS, fmt_s(to_stop)
    _check_safe(rec, robot_model)
    _plant_constraints_ok(rec)
    assert code == 0, stack.output()[-3000:]
    report_line("estimator SIGKILL", planner_silent_after_last_state=fmt_s(last_cmd.arrival_ns - last_state.arrival_ns),
                stop_after_last_cmd=fmt_s(to_stop), recovery_after_kill=fmt_s(resumed.arrival_ns - t_kill),
                converged_after_kill=fmt_s(rec.events("converged")[-1].arrival_ns - t_kill))


FREEZES = {"planner": 4, "estimator": 2}  # SIGSTOPs per test
FREEZE_S = 0.8  # each: longer than the watchdog (0.3 s) and the planner's state age limit (0.3 s)
#: A command whose state is older than this when it reaches the plant is stale for sure
#: (limit 2 tau, plus the recorder's polling and the transport).
STALE_NS = WATCHDOG_NS + 50_000_000
#: The planner checks a state's age before it solves and stamps the command after: allow a solve.
SOLVE_NS = 50_000_000


def _aim_at_solve(rec) -> None:
    """Return as the planner starts a solve: when the state of its next control instant arrives
    (the planner answers the first state at or after each instant, one period apart)."""
    n = len(rec["cmd"])
    rec.until(lambda: len(rec["cmd"]) > n, 10, "a command")
    next_instant = codec.time_to_ns(rec["cmd"][-1].msg.state_stamp) + TAU_NS
    seen = len(rec["robot_state"])
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        rec.poll()  # every stream, so that arrival times stay exact
        if any(s.stamp_ns >= next_instant for s in rec["robot_state"][seen:]):
            return
    raise TimeoutError("no robot_state for the next control instant")


@pytest.mark.parametrize("instance", ["planner", "estimator"])
def test_frozen_node_robot_stops_and_no_stale_command_is_applied(tmp_path, robot_name, robot_model, instance):
    """SIGSTOP for 0.8 s (planner: aimed at its solve, so a command is caught half made), then SIGCONT."""
    stack = _stack(tmp_path, robot_name)
    windows = []
    try:
        rec = stack.recorder(RECORDED)
        _wait_motion(rec, stack)
        pid = stack.pid(instance)
        for _ in range(FREEZES[instance]):
            if instance == "planner":
                _aim_at_solve(rec)
            t_stop = time.time_ns()
            os.kill(pid, signal.SIGSTOP)
            try:
                rec.run_for(FREEZE_S)
            finally:
                os.kill(pid, signal.SIGCONT)
            t_cont = time.time_ns()
            rec.until(lambda: any(s.arrival_ns > t_cont for s in rec["cmd"]), 30, "commands after SIGCONT", stack.alive)
            rec.run_for(1.0)  # whatever was queued during the freeze has arrived by now
            windows.append((t_stop, t_cont))
        rec.until(lambda: bool(rec.events("converged")), 150, "convergence after the freezes", stack.alive)
    finally:
        code = stack.stop()
    answers = lambda c: codec.time_to_ns(c.msg.state_stamp)  # noqa: E731  the state a command answers
    stale = [c for c in rec["cmd"] if c.arrival_ns - answers(c) > STALE_NS]
    findings, to_stop, to_fresh, bursts = [], [], [], []
    for t_stop, t_cont in windows:
        last_cmd = last_before(rec["cmd"], t_cont)
        after = [c for c in rec["cmd"] if c.arrival_ns > t_cont]
        stop, dt = _stop_window(rec, last_cmd, after[0])
        if stop is None or dt > WATCHDOG_NS + STOPPING_NS + SAMPLE_NS:
            findings.append(f"freeze at {fmt_s(t_stop)}: no stop within 2 tau + braking ({fmt_s(dt)})")
            continue
        to_stop.append(dt)
        stale_ids = {id(c) for c in stale}
        fresh = next(c for c in after if id(c) not in stale_ids)
        to_fresh.append(fresh.arrival_ns - t_cont)
        # stale commands are discarded by their stamps: nothing moves the robot before a fresh one
        until = rec.plant_time_at(fresh.arrival_ns)
        moved = [s for s in rec["joint_states"] if stop <= s.stamp_ns < until and not stopped(s.msg)]
        if moved:
            findings.append(f"freeze at {fmt_s(t_stop)}: the robot moved {fmt_s(until - moved[0].stamp_ns)} before "
                            "the first fresh command reached the plant")
        # how many commands came within one period after the wake (reported: the planner answers
        # the estimator's backlog of states that are still within its age limit)
        arrivals = [c.arrival_ns for c in after if c.arrival_ns < t_cont + 1_000_000_000]
        bursts.append(max((sum(1 for b in arrivals if a <= b < a + TAU_NS) for a in arrivals), default=0))
    # every command that reached the plant stale must have been refused there
    rejected = _rejected_total(rec)
    if len(stale) > rejected:
        worst = max(c.arrival_ns - answers(c) for c in stale)
        findings.append(f"{len(stale)} commands reached the plant with a state older than {fmt_s(STALE_NS)} "
                        f"(worst {fmt_s(worst)}), the plant refused {rejected}: "
                        f"{sorted({(c.stamp_ns - answers(c)) // 1_000_000 for c in stale})} ms between state and header stamp")
    # the planner's own contract: it never sends a command for a state older than max_state_age_s
    late = [c for c in rec["cmd"] if c.stamp_ns - answers(c) > WATCHDOG_NS + SOLVE_NS]
    if late:
        findings.append(f"the planner sent {len(late)} commands stamped > 2 tau after their state "
                        f"({[round((c.stamp_ns - answers(c)) * 1e-9, 3) for c in late]} s; fallback "
                        f"{[int(c.msg.fallback) for c in late]})")
    report_line(f"{instance} SIGSTOP {FREEZE_S:g} s x{len(windows)} + SIGCONT",
                stop_after_last_cmd=fmt_s(max(to_stop)) if to_stop else "-",
                stale_commands_on_wire=len(stale), refused_by_plant=rejected,
                fresh_command_after_sigcont=fmt_s(max(to_fresh)) if to_fresh else "-",
                max_commands_in_one_period_after_wake=max(bursts, default=0),
                findings=len(findings))
    print("\n".join(findings))
    assert findings == [], findings
    _check_safe(rec, robot_model)
    _plant_constraints_ok(rec)
    assert code == 0, stack.output()[-3000:]


def _rejected_total(rec) -> int:
    """Commands the plant refused as stale or too old, over the whole run."""
    v = values(rec.statuses("plant: drives")[-1][1])
    return sum(int(v.get(k, 0)) for k in ("commands.rejected.too_old", "commands.rejected.stale"))


def test_logger_killed_file_recovers_and_the_loop_does_not_notice(tmp_path, robot_name):
    """SIGKILL the logger mid-run: ``mmpc recover`` gives a valid file missing at most the open
    chunk (<= chunk_max_age_s = 0.5 s of samples), and the control loop goes on untouched."""
    import subprocess

    from mmpc.logger.params import CHUNK_MAX_AGE_S
    from mmpc.logger.samples import read_samples
    from mmpc.runtime.testing import mmpc_command

    log = tmp_path / "run.mcap"
    stack = _stack(tmp_path, robot_name, logger={"required": False, "params": {"out": str(log)}})
    try:
        rec = stack.recorder(RECORDED)
        _wait_motion(rec, stack, n_cmd=10)
        rec.run_for(2.0)  # a few chunks on disk
        n_before = len(rec["cmd"])
        pid = stack.pid("logger")
        t_kill = time.time_ns()
        os.kill(pid, signal.SIGKILL)
        rec.until(lambda: len(rec["cmd"]) >= n_before + 20, 30, "20 more control periods", stack.alive)
    finally:
        code = stack.stop()
    cut_size = log.stat().st_size
    done = subprocess.run(mmpc_command("recover", str(log), "-o", str(tmp_path / "fixed.mcap")),
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    logged = {codec.time_to_ns(codec.decode(s.payload, s.type_name).header.stamp)
              for s in read_samples(tmp_path / "fixed.mcap", ["/cmd"])}
    sent = [s for s in rec["cmd"] if s.arrival_ns < t_kill]
    missing = [s for s in sent if s.stamp_ns not in logged]
    # what is missing is the tail: the samples of the last, open chunk
    assert missing == sent[len(sent) - len(missing):]
    tail_s = (t_kill - missing[0].arrival_ns) * 1e-9 if missing else 0.0
    assert tail_s <= CHUNK_MAX_AGE_S + 0.2, (len(missing), tail_s)  # + one logger tick and the queue
    assert len(logged) >= len(sent) - len(missing) > 0
    # the loop did not notice: no watchdog trip and no gap in the commands around the kill
    # (-1 s .. +3 s; a loaded machine may make the loop miss elsewhere, which is not this fault)
    near = lambda t: -1_000_000_000 < t - t_kill < 3_000_000_000  # noqa: E731
    around = [s for s in rec["cmd"] if near(s.arrival_ns)]
    gaps = np.diff([s.stamp_ns for s in around])  # as the planner sent them
    trips = [e for e in rec.events("watchdog") if near(e.arrival_ns)]
    assert trips == [] and gaps.max() < WATCHDOG_NS, (len(trips), gaps.max())
    assert code == 0, stack.output()[-3000:]
    report_line("logger SIGKILL", cut_file_bytes=cut_size, lost_cmd_samples=len(missing),
                lost_tail=f"{tail_s:.3f} s", max_cmd_gap_around_kill=fmt_s(int(gaps.max())),
                watchdog_trips_around_kill=len(trips))
