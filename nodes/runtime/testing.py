"""Helpers to run real node processes beside a test session (used by tests/conftest.py and benchmarks).

    router = RouterProcess.start()                       # mmpc router on a free 127.0.0.1 port
    session = TestSession(router.endpoint, robot="t1")
    node = start_node_process("echo", endpoint=router.endpoint, robot="t1", params={"expect": 3})
    node.wait_ready(session)                              # its liveliness token is up
    session.subscribe("bench/pong")
    session.publish("bench/ping", codec.new("mmpc_msgs/msg/Command"))
    rx = session.wait_for("bench/pong", timeout=5)       # -> Received (rx.msg, rx.stamp_ns, ...)
    assert node.stop() == 0                               # SIGTERM, wait, exit code
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import zenoh

from mmpc.msgs import codec, topics
from mmpc.runtime.inputs import Received
from mmpc.runtime.session import ZenohParams, open_session
from mmpc.runtime.processes import free_port, mmpc_command, node_command, wait_for_port  # noqa: F401 (re-exported)
from mmpc.runtime.wire import Inbox, Outbox


class _Process:
    """A child process whose combined output goes to a log file."""

    def __init__(self, argv: list[str], log_path: Path, env: dict[str, str] | None = None) -> None:
        self.argv = argv
        self.log_path = Path(log_path)
        self._log = open(self.log_path, "wb")
        # MMPC_PARENT_PID: the child stops by itself if this process dies without stopping it
        self.popen = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      env={**os.environ, "MMPC_PARENT_PID": str(os.getpid()), **(env or {})})
        self.stop_duration_s: float | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        """Send ``sig`` (unless already exited), wait, SIGKILL after ``timeout_s``; the exit code.

        ``stop_duration_s`` is the time from the signal to the exit.
        """
        if self.alive():
            t0 = time.monotonic()
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
            self.stop_duration_s = time.monotonic() - t0
        self._log.close()
        return self.popen.returncode


class RouterProcess(_Process):
    """``mmpc router`` on 127.0.0.1 (a free port by default), ready when it accepts connections."""

    def __init__(self, port: int, log_path: Path) -> None:
        self.port = port
        self.endpoint = f"tcp/127.0.0.1:{port}"
        super().__init__(mmpc_command("router", "--listen", self.endpoint), log_path)

    @classmethod
    def start(cls, port: int | None = None, log_path: Path | None = None, timeout_s: float = 10.0) -> "RouterProcess":
        port = free_port() if port is None else port
        if log_path is None:
            log_path = Path(tempfile.mkstemp(prefix="mmpc-router-", suffix=".log")[1])
        router = cls(port, log_path)
        if not wait_for_port("127.0.0.1", port, timeout_s, router.alive):
            router.stop()
            raise RuntimeError(f"mmpc router did not start on {router.endpoint}: {router.output()[-2000:]}")
        return router


class NodeProcess(_Process):
    """``mmpc node KIND`` as a child process."""

    def __init__(self, kind: str, instance: str, robot: str, argv: list[str], log_path: Path, env: dict) -> None:
        self.kind, self.instance, self.robot = kind, instance, robot
        super().__init__(argv, log_path, env)

    def wait_ready(self, session: "TestSession", timeout_s: float = 20.0) -> None:
        """Wait for the node's liveliness token; raises RuntimeError (with its output) if it dies or times out."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not self.alive():
                raise RuntimeError(f"node {self.instance} exited with code {self.popen.returncode} before it was ready:\n"
                                   f"{self.output()[-4000:]}")
            if session.node_alive(self.instance):
                return
            time.sleep(0.05)
        raise RuntimeError(f"node {self.instance} not ready after {timeout_s} s:\n{self.output()[-4000:]}")


def start_node_process(kind: str, *, endpoint: str, robot: str = topics.DEFAULT_ROBOT, name: str | None = None,
                       params: dict | None = None, params_files: Sequence[str | Path] = (), timing: str = "realtime",
                       seed: int = 0, scenario: dict | None = None, extra_args: Sequence[str] = (),
                       log_path: Path | None = None, env: dict | None = None) -> NodeProcess:
    """Start ``mmpc node KIND`` connected to ``endpoint`` (not waiting for it: see ``wait_ready``)."""
    instance = name or kind
    argv = node_command(kind, "--name", instance, "--robot", robot, "--timing", timing, "--seed", str(seed),
                        "--connect", endpoint)
    for f in params_files:
        argv += ["--params", str(f)]
    if params:
        argv += ["--params-json", json.dumps(params)]
    if scenario is not None:
        argv += ["--scenario-json", json.dumps(scenario)]
    argv += list(extra_args)
    if log_path is None:
        log_path = Path(tempfile.mkstemp(prefix=f"mmpc-{instance}-", suffix=".log")[1])
    return NodeProcess(kind, instance, robot, argv, log_path, {"PYTHONUNBUFFERED": "1", **(env or {})})


class TestSession:
    """A zenoh session beside the nodes under test: publish, subscribe and wait on table topics."""

    __test__ = False  # not a pytest test class

    def __init__(self, endpoint: str, robot: str = topics.DEFAULT_ROBOT) -> None:
        self.robot = robot
        self.session: zenoh.Session = open_session(ZenohParams(connect=[endpoint]))
        self._outboxes: dict[str, Outbox] = {}
        self._inboxes: dict[str, Inbox] = {}

    def __enter__(self) -> "TestSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if not self.session.is_closed():
            self.session.close()

    # -- publishing
    def outbox(self, topic: str) -> Outbox:
        if topic not in self._outboxes:
            self._outboxes[topic] = Outbox(self.session, topic, self.robot)
        return self._outboxes[topic]

    def publish(self, topic: str, msg: Any) -> codec.Attachment:
        """Publish ``msg`` on ``topic`` like a node would (encoding, attachment, QoS of the table)."""
        return self.outbox(topic).put(msg)

    def publish_raw(self, topic: str, payload: bytes, *, encoding: str | None = None,
                    attachment: bytes | None | str = "auto") -> None:
        """Publish arbitrary bytes on ``topic`` (``attachment="auto"``: a valid next attachment)."""
        out = self.outbox(topic)
        if attachment == "auto":
            out.sequence_number += 1
            attachment = codec.Attachment(out.sequence_number, time.time_ns(), out.gid).to_bytes()
        elif isinstance(attachment, str):
            raise TypeError(f"publish_raw({topic}): attachment: expected bytes, None or 'auto', got {attachment!r}")
        out.put_raw(payload, encoding=encoding or out.encoding, attachment=attachment)

    # -- receiving
    def subscribe(self, topic: str, *, depth: int = 100_000) -> Inbox:
        """Start receiving ``topic`` now (a FIFO that never drops); idempotent."""
        if topic not in self._inboxes:
            self._inboxes[topic] = Inbox(self.session, topic, self.robot, depth=depth, overflow="block",
                                         wake=threading.Event())
        return self._inboxes[topic]

    def wait_for(self, topic: str, timeout: float = 5.0, predicate: Callable[[Received], bool] | None = None) -> Received:
        """The next sample of ``topic`` (matching ``predicate``); TimeoutError if none in ``timeout`` s.

        Subscribes on first use: call :meth:`subscribe` first if the sample may come before.
        """
        inbox = self.subscribe(topic)
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            left = deadline - time.monotonic()
            rx = inbox.recv(max(left, 0.0)) if left > 0 else inbox.try_recv()
            if rx is None:
                raise TimeoutError(f"no sample on '{topic}'{' matching' if predicate else ''} within {timeout} s "
                                   f"({seen} other samples; dropped: {inbox.checker.counts()})")
            if predicate is None or predicate(rx):
                return rx
            seen += 1

    def collect(self, topic: str, n: int, timeout: float = 10.0) -> list[Received]:
        """The next ``n`` samples of ``topic``; TimeoutError when fewer arrive in ``timeout`` s."""
        inbox = self.subscribe(topic)
        out: list[Received] = []
        deadline = time.monotonic() + timeout
        while len(out) < n:
            left = deadline - time.monotonic()
            rx = inbox.recv(left) if left > 0 else None
            if rx is None:
                raise TimeoutError(f"{len(out)} of {n} samples on '{topic}' within {timeout} s")
            out.append(rx)
        return out

    def wait_for_event(self, event: str, timeout: float = 5.0) -> Received:
        """The next ``events`` sample whose first word is ``event``."""
        return self.wait_for("events", timeout, lambda rx: rx.msg.data.split(" ", 1)[0] == event)

    def wait_for_diagnostics(self, predicate: Callable[[Any], bool], timeout: float = 5.0) -> Any:
        """The next DiagnosticStatus (any node) for which ``predicate(status)`` holds."""
        found: list[Any] = []

        def match(rx: Received) -> bool:
            for st in rx.msg.status:
                if predicate(st):
                    found.append(st)
                    return True
            return False

        self.wait_for("diagnostics", timeout, match)
        return found[0]

    # -- nodes
    def node_alive(self, instance: str, timeout_s: float = 1.0) -> bool:
        """Whether the liveliness token of node ``instance`` is up."""
        key = topics.node_token_key(instance, self.robot)
        replies = self.session.liveliness().get(key, timeout=timeout_s)
        return any(r.ok is not None for r in replies)

    def wait_for_node(self, instance: str, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not self.node_alive(instance):
            if time.monotonic() > deadline:
                raise TimeoutError(f"node '{instance}' not up within {timeout} s")
            time.sleep(0.05)


def diagnostics_values(status: Any) -> dict[str, str]:
    """The key-value pairs of a DiagnosticStatus as a dict."""
    return {kv.key: kv.value for kv in status.values}
