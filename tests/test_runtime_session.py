"""Session configs (safe defaults, overrides), the router command and the node command line."""
import json
import signal
import subprocess
import time

import pytest

from mmpc.errors import ConfigError
from mmpc.runtime.session import ZenohParams, open_session, zenoh_config
from mmpc.runtime.testing import RouterProcess, TestSession, free_port, mmpc_command


def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_safe_defaults():
    conf = zenoh_config(ZenohParams())
    assert _get(conf, "mode") == "client"
    assert _get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(conf, "listen/endpoints") == []
    assert _get(conf, "scouting/multicast/enabled") is False
    assert _get(conf, "scouting/gossip/enabled") is False
    router = zenoh_config(ZenohParams(), default_mode="router")
    assert _get(router, "mode") == "router" and _get(router, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(router, "connect/endpoints") == []


def test_environment_overrides():
    env = {"MMPC_ZENOH_CONNECT": "tcp/198.18.0.1:7447, tcp/198.18.0.2:7447", "MMPC_ZENOH_MODE": "peer",
           "MMPC_ZENOH_LISTEN": "tcp/127.0.0.1:0"}
    params = ZenohParams().with_env(env)
    assert params.connect == ["tcp/198.18.0.1:7447", "tcp/198.18.0.2:7447"] and params.mode == "peer"
    conf = zenoh_config(params)
    assert _get(conf, "mode") == "peer" and _get(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    with pytest.raises(ConfigError, match="MMPC_ZENOH_MODE='server'"):
        ZenohParams().with_env({"MMPC_ZENOH_MODE": "server"})


def test_a_config_file_is_the_base_and_fields_override_it(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", connect: { endpoints: ["tcp/10.0.0.1:7447"] }, scouting: { multicast: { enabled: true } } }')
    conf = zenoh_config(ZenohParams().with_env({"MMPC_ZENOH_CONFIG": str(f)}))
    assert _get(conf, "mode") == "peer" and _get(conf, "connect/endpoints") == ["tcp/10.0.0.1:7447"]
    assert _get(conf, "scouting/multicast/enabled") is True  # the file's choice
    conf = zenoh_config(ZenohParams(config_file=str(f), connect=["tcp/10.0.0.2:7447"]))
    assert _get(conf, "connect/endpoints") == ["tcp/10.0.0.2:7447"]
    f.write_text("{ mode: ")
    with pytest.raises(ConfigError, match="invalid zenoh config"):
        zenoh_config(ZenohParams(config_file=str(f)))


def test_open_session_gives_up_with_a_clear_error():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with pytest.raises(ConnectionError, match=f"cannot open a zenoh session to {endpoint} within 0.3 s"):
        open_session(ZenohParams(connect=[endpoint], open_timeout_s=0.3))


def test_router_serves_and_stops_on_sigterm(tmp_path):
    router = RouterProcess.start(log_path=tmp_path / "router.log")
    try:
        with TestSession(router.endpoint, "r1") as a, TestSession(router.endpoint, "r1") as b:
            b.subscribe("events")
            time.sleep(0.2)
            from mmpc.msgs import codec
            a.publish("events", codec.new("std_msgs/msg/String", data="hello there"))
            assert b.wait_for_event("hello").msg.data == "hello there"
    finally:
        code = router.stop(signal.SIGTERM)
    assert code == 0 and "serving on" in router.output() and "stopped" in router.output()


def test_a_node_started_before_the_router_waits_for_it(tmp_path):
    port = free_port()
    from mmpc.runtime.testing import start_node_process
    node = start_node_process("echo", endpoint=f"tcp/127.0.0.1:{port}", robot="w1", log_path=tmp_path / "echo.log")
    try:
        time.sleep(0.5)
        assert node.alive()
        router = RouterProcess.start(port=port, log_path=tmp_path / "router.log")
        try:
            with TestSession(router.endpoint, "w1") as s:
                node.wait_ready(s, timeout_s=20)
        finally:
            assert node.stop() == 0
            router.stop()
    finally:
        node.stop()


def _mmpc(*args, timeout=30):
    return subprocess.run(mmpc_command(*args), capture_output=True, text=True, timeout=timeout)


def test_node_command_line_errors_are_one_line_exit_2(tmp_path):
    r = _mmpc("node", "nosuch")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "unknown node type 'nosuch'" in r.stderr
    r = _mmpc("node", "talker", "--set", "rate_hz=fast")
    assert r.returncode == 2 and "--set: key 'rate_hz': expected float, got 'fast'" in r.stderr
    f = tmp_path / "talker.yaml"
    f.write_text("rate: 3\n")
    r = _mmpc("node", "talker", "--params", str(f))
    assert r.returncode == 2 and f"{f}: unknown key 'rate'" in r.stderr
    r = _mmpc("node", "talker", "--params-json", "[1]")
    assert r.returncode == 2 and "expected a JSON mapping" in r.stderr


def test_node_print_params_layers(tmp_path):
    f = tmp_path / "talker.yaml"
    f.write_text("rate_hz: 5\nburst: 2\n")
    r = _mmpc("node", "talker", "--params", str(f), "--params-json", '{"burst": 3, "count": 9}', "--set", "count=10",
              "--print-params")
    assert r.returncode == 0, r.stderr
    import yaml
    assert yaml.safe_load(r.stdout) | {} == {"count": 10, "rate_hz": 5.0, "burst": 3, "skip": [], "start_delay_s": 0.0,
                                             "exit_when_done": False, "done_event": "talker_done"}


def test_children_do_not_outlive_the_process_that_started_them(zenoh_router, tmp_path):
    import os

    # a shell starts a node and a router in the background with MMPC_PARENT_PID = its pid, then exits
    node = " ".join(mmpc_command("node", "misbehave", "--connect", zenoh_router.endpoint, "--robot", "orphan"))
    router = " ".join(mmpc_command("router", "--listen", f"tcp/127.0.0.1:{free_port()}"))
    script = f'export MMPC_PARENT_PID=$$; {node} > {tmp_path}/n.log 2>&1 & echo $!; {router} > {tmp_path}/r.log 2>&1 & echo $!; sleep 2'
    r = subprocess.run(["sh", "-c", script], capture_output=True, text=True, timeout=30)
    pids = [int(x) for x in r.stdout.split()]
    deadline = time.monotonic() + 15
    alive = pids
    while alive and time.monotonic() < deadline:
        alive = [p for p in pids if _alive(p)]
        time.sleep(0.1)
    for p in alive:
        os.kill(p, signal.SIGKILL)
    assert not alive, (tmp_path / "n.log").read_text() + (tmp_path / "r.log").read_text()
    assert "is gone: stopping" in (tmp_path / "n.log").read_text()
    assert "is gone: stopping" in (tmp_path / "r.log").read_text()


def _alive(pid: int) -> bool:
    import os
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not reaped by init yet) counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
