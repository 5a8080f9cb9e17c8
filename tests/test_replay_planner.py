"""Replaying a lockstep run's estimator outputs into a fresh planner reproduces the recorded
commands exactly (byte for byte, every one), when the planner's choices do not depend on the
wall clock (no solve time budget)."""
from __future__ import annotations

import subprocess
import time

import pytest

from mmpc.logger import samples as smp
from mmpc.msgs import codec
from mmpc.runtime.testing import mmpc_command

pytestmark = pytest.mark.slow

N_COMMANDS = 30
# No time budget: with one, a solve that overran in one run and not in the other (CPU load)
# takes a fallback there, and the commands (and the warm starts after them) differ.
PLANNER = {"nmpc": {"time_budget_s": None}}


def _by_state_stamp(payloads):
    out = {}
    for p in payloads:
        out[codec.time_to_ns(codec.decode(p, "mmpc_msgs/msg/Command").state_stamp)] = p
    return out


def test_lockstep_replay_into_a_fresh_planner_gives_the_recorded_commands(start_node, test_session, zenoh_router, tmp_path):
    path = tmp_path / "lockstep.mcap"
    test_session.subscribe("cmd")
    logger = start_node("logger", params={"out": str(path)}, timing="lockstep")
    planner = start_node("planner", params=PLANNER, timing="lockstep")
    estimator = start_node("estimator", timing="lockstep")
    plant = start_node("plant", timing="lockstep")
    test_session.collect("cmd", N_COMMANDS, timeout=300)
    for node in (plant, estimator, planner):
        assert node.stop() == 0
    time.sleep(0.5)
    assert logger.stop() == 0
    recorded = _by_state_stamp(s.payload for s in smp.read_samples(path, ["/cmd"]))
    states = [s for s in smp.read_samples(path, ["/robot_state"])]
    assert len(recorded) >= N_COMMANDS and len(states) >= len(recorded)

    test_session.subscribe("cmd").drain()  # forget the live run's commands
    start_node("planner", name="planner2", params=PLANNER, timing="lockstep")
    out = subprocess.run(mmpc_command("replay", str(path), "--lockstep", "--topics", "robot_state", "clock",
                                      "--connect", zenoh_router.endpoint, "--delay-s", "0.3"),
                         capture_output=True, text=True, timeout=300)
    state_stamps = [codec.stamp_ns_of(codec.decode(s.payload, "mmpc_msgs/msg/RobotState")) for s in states]
    assert out.returncode == 0 and "got no cmd" not in out.stderr, (
        out.stderr, "recorded states without a recorded cmd:", [t for t in state_stamps if t not in recorded])
    fresh = _by_state_stamp(rx.payload for rx in test_session.subscribe("cmd").drain())
    # every state the recorded planner answered gets the very same command again
    assert {k: fresh.get(k) for k in recorded} == recorded
