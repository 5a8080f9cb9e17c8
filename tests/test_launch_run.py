"""mmpc launch as a process: prefixing, exit codes, stop conditions, escalation, restarts."""
import re
import signal
import subprocess
import time

import pytest
import yaml

from mmpc.runtime.processes import free_port, mmpc_command
from mmpc.runtime.testing import RouterProcess


def _write(tmp_path, doc, name="launch.yaml"):
    doc.setdefault("router", {}).setdefault("endpoint", f"tcp/127.0.0.1:{free_port()}")
    doc.setdefault("robot", "l" + str(free_port()))
    doc.setdefault("shutdown", {"sigint_timeout_s": 1.0, "sigterm_timeout_s": 1.0})
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc))
    return path


def _launch(path, *args, timeout=60):
    return subprocess.run(mmpc_command("launch", str(path), *args), capture_output=True, text=True, timeout=timeout)


def _summary(out: str) -> str:
    return [line for line in out.splitlines() if line.startswith("[launch]")][-1]


def test_output_is_prefixed_and_the_stop_event_ends_the_run_with_code_0(tmp_path):
    path = _write(tmp_path, {"stop_on_event": "converged", "nodes": {
        "alpha": {"node": "misbehave", "params": {"lines": ["first line", "second line"]}},
        "beta": {"node": "misbehave", "params": {"event_after_s": 0.5, "event": "converged"}},
    }})
    r = _launch(path)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert "[alpha] first line" in lines and "[alpha] second line" in lines
    assert any(re.match(r"\[router\] mmpc router: serving on tcp/127\.0\.0\.1:\d+", ln) for ln in lines)
    assert "[launch] alpha is up" in lines and "[launch] beta is up" in lines
    assert "event 'converged' (from beta)" in _summary(r.stdout)
    assert "alpha exited with code 0; beta exited with code 0; exit code 0" in _summary(r.stdout)
    assert all(re.match(r"^\[[a-z_-]+\] ", ln) for ln in lines), "every line carries a prefix"


def test_a_failed_required_node_makes_the_exit_code_non_zero(tmp_path):
    path = _write(tmp_path, {"nodes": {
        "worker": {"node": "misbehave", "params": {"exit_after_s": 0.3, "exit_code": 3}},
        "bystander": {"node": "misbehave"},
    }})
    r = _launch(path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "required node worker exited with code 3" in _summary(r.stdout)
    assert "bystander exited with code 0" in _summary(r.stdout)


def test_an_optional_node_may_fail_and_the_run_goes_on(tmp_path):
    path = _write(tmp_path, {"duration_s": 2.0, "nodes": {
        "flaky": {"node": "misbehave", "required": False, "params": {"exit_after_s": 0.2, "exit_code": 5}},
        "steady": {"node": "misbehave"},
    }})
    r = _launch(path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "[launch] flaky exited with code 5 (optional: the run goes on)" in r.stdout
    assert "duration 2 s reached" in _summary(r.stdout)


def test_restart_on_failure_with_a_maximum_count_and_backoff(tmp_path):
    path = _write(tmp_path, {"nodes": {
        "crasher": {"node": "misbehave", "restart": "on-failure", "max_restarts": 2, "restart_backoff_s": 0.2,
                    "params": {"lines": ["starting"], "exit_after_s": 0.2, "exit_code": 4}},
    }})
    r = _launch(path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert r.stdout.count("[crasher] starting") == 3  # the first run and two restarts
    assert "[launch] crasher exited with code 4; restart 1/2 in 0.2 s" in r.stdout
    assert "[launch] crasher exited with code 4; restart 2/2 in 0.4 s" in r.stdout  # the backoff doubles
    assert "crasher exited with code 4 (2 restarts)" in _summary(r.stdout)


def test_no_restart_by_default(tmp_path):
    path = _write(tmp_path, {"nodes": {"crasher": {"node": "misbehave", "params": {"lines": ["starting"], "exit_after_s": 0.2,
                                                                                     "exit_code": 4}}}})
    r = _launch(path)
    assert r.returncode == 1 and r.stdout.count("[crasher] starting") == 1


def test_a_child_ignoring_sigint_gets_sigterm(tmp_path):
    path = _write(tmp_path, {"duration_s": 1.5, "nodes": {"deaf": {"node": "misbehave", "params": {"ignore_sigint": True}}}})
    r = _launch(path)
    assert r.returncode == 0, r.stdout + r.stderr  # it ended cleanly on SIGTERM
    assert "[launch] sending SIGTERM to deaf" in r.stdout and "SIGKILL" not in r.stdout


def test_a_child_ignoring_sigint_and_sigterm_gets_sigkill_and_fails_the_run(tmp_path):
    path = _write(tmp_path, {"duration_s": 1.5, "nodes": {
        "stone": {"node": "misbehave", "params": {"ignore_sigint": True, "ignore_sigterm": True}}}})
    t0 = time.monotonic()
    r = _launch(path)
    assert r.returncode == 1, r.stdout + r.stderr
    out = r.stdout
    assert out.index("[launch] sending SIGTERM to stone") < out.index("[launch] sending SIGKILL to stone")
    assert "stone killed by SIGKILL after SIGKILL" in _summary(out)
    assert time.monotonic() - t0 < 50


def test_ctrl_c_stops_everything_with_code_0(tmp_path):
    path = _write(tmp_path, {"nodes": {"a": {"node": "misbehave", "params": {"lines": ["up"]}}, "b": {"node": "misbehave"}}})
    proc = subprocess.Popen(mmpc_command("launch", str(path)), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen = []
    while not (any("a is up" in s for s in seen) and any("b is up" in s for s in seen)):
        line = proc.stdout.readline()
        assert line, "".join(seen)
        seen.append(line)
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=30)
    out = "".join(seen) + rest
    assert proc.returncode == 0, out
    assert "SIGINT received" in _summary(out) and "a exited with code 0; b exited with code 0" in _summary(out)
    assert "[router] mmpc router: stopped" in out


def _launch_until(path, line: str) -> tuple[subprocess.Popen, list[str]]:
    """Start the launcher; return once ``line`` is in its output (and what it printed)."""
    proc = subprocess.Popen(mmpc_command("launch", str(path)), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen = []
    while not any(line in s for s in seen):
        out = proc.stdout.readline()
        assert out, "".join(seen)
        seen.append(out)
    return proc, seen


def test_a_node_caught_in_its_shutdown_by_the_stop_sigint_ended_cleanly(tmp_path):
    """The plant ends by itself (stop_after_s) and is finalising when the run is stopped (Ctrl-C
    right after its `finished` event): it dies from the launcher's own SIGINT, a clean stop."""
    path = _write(tmp_path, {"nodes": {"sim": {"node": "misbehave", "params": {"exit_after_s": 0.3, "linger_s": 30.0}}}})
    proc, seen = _launch_until(path, "[sim] lingering")
    proc.send_signal(signal.SIGINT)
    rest, _ = proc.communicate(timeout=30)
    out = "".join(seen) + rest
    assert proc.returncode == 0, out
    assert "SIGINT received; sim stopped by SIGINT; exit code 0" in _summary(out)
    assert "SIGTERM" not in out  # it went at the first signal


def test_a_node_dying_from_a_signal_on_its_own_fails_the_run(tmp_path):
    path = _write(tmp_path, {"nodes": {
        "victim": {"node": "misbehave", "params": {"exit_after_s": 0.3, "exit_signal": "SIGINT"}},
        "bystander": {"node": "misbehave"}}})
    r = _launch(path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "required node victim killed by SIGINT" in _summary(r.stdout)
    summary = _summary(r.stdout)
    assert "; victim killed by SIGINT;" in summary and "; bystander exited with code 0;" in summary


def test_an_external_router(tmp_path):
    router = RouterProcess.start(log_path=tmp_path / "router.log")
    try:
        path = _write(tmp_path, {"router": {"mode": "external", "endpoint": router.endpoint}, "stop_on_event": "done",
                                 "nodes": {"n": {"node": "misbehave", "params": {"event_after_s": 0.3, "event": "done"}}}})
        r = _launch(path)
        assert r.returncode == 0, r.stdout + r.stderr
        assert "[router]" not in r.stdout and "event 'done'" in _summary(r.stdout)
        assert router.alive()
    finally:
        assert router.stop() == 0


def test_after_orders_the_start(tmp_path):
    path = _write(tmp_path, {"stop_on_event": "echo_done", "nodes": {
        "talker": {"params": {"count": 300, "rate_hz": 300, "burst": 3}, "after": ["echo"]},
        "echo": {"params": {"expect": 300, "answer": False}},
    }})
    r = _launch(path)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert out.index("[launch] echo is up") < out.index("[launch] talker is up")
    assert "received=300 lost=0 out_of_order=0" in _summary(out)  # nothing sent before the echo listened


@pytest.mark.parametrize("bad", ["--duration=-1", "--set=seed=x"])
def test_bad_command_line_overrides_exit_2(tmp_path, bad):
    path = _write(tmp_path, {"nodes": {"n": {"node": "misbehave"}}})
    r = _launch(path, bad)
    assert r.returncode == 2 and r.stderr.count("\n") == 1


def test_an_unreachable_external_router_is_a_clear_failure(tmp_path):
    path = _write(tmp_path, {"router": {"mode": "external", "endpoint": f"tcp/127.0.0.1:{free_port()}",
                                        "ready_timeout_s": 1.0}, "nodes": {"n": {"node": "misbehave"}}})
    r = _launch(path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "cannot open a zenoh session to tcp/127.0.0.1:" in r.stdout and "Traceback" not in r.stdout + r.stderr


def test_the_run_ends_when_every_node_has_ended(tmp_path):
    path = _write(tmp_path, {"nodes": {
        "a": {"node": "misbehave", "required": False, "params": {"exit_after_s": 0.2}},
        "b": {"node": "misbehave", "required": False, "params": {"exit_after_s": 0.4, "exit_code": 1}}}})
    r = _launch(path)
    assert r.returncode == 0, r.stdout + r.stderr  # optional nodes may fail
    assert _summary(r.stdout).startswith("[launch] every node ended; a exited with code 0; b exited with code 1")
