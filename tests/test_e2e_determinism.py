"""Lockstep determinism: two runs of the default launch file with the same seed record the same
command stream, byte for byte; another seed changes it (slow)."""
from __future__ import annotations

import sys

import pytest

from helpers_e2e import cmd_payloads, log_tail
from mmpc.paths import LAUNCH_DIR
from mmpc.tools.scenarios import RunRequest, run_scenarios

pytestmark = pytest.mark.slow

TIME_LIMIT_S = 15.0  # simulated: 100 control periods of the approach (scenario 1 converges after ~70 s)


def _run(out, seed: int) -> list[bytes]:
    (r,) = run_scenarios([RunRequest("default", LAUNCH_DIR / "default.yaml")], out, seed=seed,
                         time_limit_s=TIME_LIMIT_S, figures=False, progress=sys.stdout)
    assert r.exit_code == 0 and r.stop == "time limit", f"{r.stop}\n{log_tail(r.log)}"
    return cmd_payloads(r.mcap)


def test_lockstep_runs_repeat_their_command_stream(tmp_path):
    # the plant applies the commands of instants 0 .. n-1, then publishes the state of instant n
    # and ends: the answer to that one is recorded only if it beats the shutdown
    n = round(TIME_LIMIT_S / 0.15)
    first, second = _run(tmp_path / "a", seed=1), _run(tmp_path / "b", seed=1)
    assert len(first) in (n, n + 1) and len(second) in (n, n + 1)  # one command a control period, none lost
    common = min(len(first), len(second))
    assert first[:common] == second[:common]
    other = _run(tmp_path / "c", seed=2)  # the comparison can fail: the sensor noise reaches the commands
    assert len(other) >= n and other[:n] != first[:n]
