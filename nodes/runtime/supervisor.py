"""Supervising child processes: start, prefix their output, restart on failure, stop with escalation.

No zenoh here: the launcher (``mmpc.runtime.launch``) owns the session and decides when to
stop; this module only manages processes. Children run in their own session (process
group), so a Ctrl-C at the terminal reaches only the launcher, which then stops them in
order: SIGINT, then SIGTERM after ``sigint_timeout_s``, then SIGKILL after
``sigterm_timeout_s``.

A child that dies from the SIGINT or SIGTERM the supervisor sent it while stopping has been
stopped as asked: that is a clean end, not a failure (a Python process whose own shutdown is
under way when the signal arrives dies from it: the interpreter puts the default handlers back
as it finalises). A child that dies from a signal on its own, or needs SIGKILL, has failed.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Literal, TextIO


@dataclass
class ChildSpec:
    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    required: bool = True
    restart: Literal["never", "on-failure"] = "never"
    max_restarts: int = 0
    restart_backoff_s: float = 0.5  # doubled after each restart


@dataclass
class Child:
    spec: ChildSpec
    popen: subprocess.Popen | None = None
    state: Literal["pending", "running", "backoff", "exited"] = "pending"
    restarts: int = 0
    returncode: int | None = None  # of the last exit
    restart_at: float = 0.0
    killed: bool = False  # needed SIGKILL to stop
    stop_signal: int | None = None  # the last orderly stop signal (SIGINT/SIGTERM) sent to this run of it
    reader: threading.Thread | None = None

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def process(self) -> subprocess.Popen:
        """The process of the current (or last) run; RuntimeError if never started."""
        if self.popen is None:
            raise RuntimeError(f"child '{self.name}' was never started")
        return self.popen

    @property
    def stopped_by_request(self) -> bool:
        """Died from the orderly stop signal the supervisor sent (a clean end)."""
        return self.stop_signal is not None and self.returncode == -self.stop_signal and not self.killed

    @property
    def failed(self) -> bool:
        """Ended for good with a non-zero code (other than dying from the stop signal it was sent),
        or had to be killed."""
        return self.state == "exited" and ((self.returncode != 0 and not self.stopped_by_request) or self.killed)

    def describe(self) -> str:
        """How it ended, e.g. ``exited with code 0``, ``stopped by SIGINT``, ``killed by SIGSEGV``."""
        if self.stop_signal is not None and self.stopped_by_request:
            return f"stopped by {signal.Signals(self.stop_signal).name}"
        return describe_exit(self.returncode)


def describe_exit(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


class Supervisor:
    """Runs :class:`ChildSpec` processes; call :meth:`poll` regularly from one thread."""

    def __init__(self, out: TextIO | None = None, log: Callable[[str], None] | None = None) -> None:
        self.out = out or sys.stdout
        self.children: dict[str, Child] = {}
        self._lock = threading.Lock()
        self.log = log or (lambda text: self.write("launch", text))

    # ---------------------------------------------------------------- output
    def write(self, name: str, line: str) -> None:
        """One line prefixed ``[name]`` (whole lines, never interleaved)."""
        with self._lock:
            self.out.write(f"[{name}] {line}\n")
            self.out.flush()

    def _pump(self, child: Child, stream) -> None:
        for raw in iter(stream.readline, b""):
            self.write(child.name, raw.decode(errors="replace").rstrip("\r\n"))
        stream.close()

    # ---------------------------------------------------------------- lifecycle
    def add(self, spec: ChildSpec) -> Child:
        if spec.name in self.children:
            raise ValueError(f"child '{spec.name}' added twice")
        child = Child(spec)
        self.children[spec.name] = child
        return child

    def start(self, name: str) -> Child:
        child = self.children[name]
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "MMPC_PARENT_PID": str(os.getpid()), **child.spec.env}
        child.popen = subprocess.Popen(child.spec.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, env=env, start_new_session=True)
        child.state, child.returncode, child.killed, child.stop_signal = "running", None, False, None
        child.reader = threading.Thread(target=self._pump, args=(child, child.popen.stdout), daemon=True,
                                        name=f"output-{name}")
        child.reader.start()
        return child

    def poll(self, now: float | None = None, *, restarting: bool = True) -> list[Child]:
        """Reap exited children, schedule and perform restarts; returns the children that ended for good."""
        now = time.monotonic() if now is None else now
        ended = []
        for child in self.children.values():
            if child.state == "running" and child.process.poll() is not None:
                child.returncode = child.process.returncode
                if child.reader is not None:
                    child.reader.join(1.0)
                policy = child.spec
                if (restarting and child.returncode != 0 and policy.restart == "on-failure"
                        and child.restarts < policy.max_restarts):
                    delay = policy.restart_backoff_s * (2 ** child.restarts)
                    child.state, child.restart_at = "backoff", now + delay
                    self.log(f"{child.name} {describe_exit(child.returncode)}; restart "
                             f"{child.restarts + 1}/{policy.max_restarts} in {delay:g} s")
                else:
                    child.state = "exited"
                    ended.append(child)
            elif child.state == "backoff" and now >= child.restart_at:
                if not restarting:
                    child.state = "exited"
                    ended.append(child)
                    continue
                child.restarts += 1
                self.start(child.name)
        return ended

    def running(self) -> list[Child]:
        return [c for c in self.children.values() if c.state == "running" and c.process.poll() is None]

    def stop(self, names: list[str] | None = None, *, sigint_timeout_s: float = 5.0, sigterm_timeout_s: float = 3.0,
             hurry: threading.Event | None = None) -> None:
        """Stop children (all by default): SIGINT, then SIGTERM, then SIGKILL after the timeouts.

        ``hurry`` set (e.g. by a second Ctrl-C) skips the rest of the current wait.
        """
        targets = [self.children[n] for n in (names or list(self.children))]
        for c in targets:
            if c.state == "backoff":
                c.state = "exited"
        for sig, timeout in ((signal.SIGINT, sigint_timeout_s), (signal.SIGTERM, sigterm_timeout_s), (signal.SIGKILL, 5.0)):
            alive = [c for c in targets if c.state == "running" and c.process.poll() is None]
            if not alive:
                break
            if sig != signal.SIGINT:
                self.log(f"sending {sig.name} to {', '.join(c.name for c in alive)}")
            for c in alive:
                if sig == signal.SIGKILL:
                    c.killed = True
                else:
                    c.stop_signal = sig
                try:
                    c.process.send_signal(sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + timeout
            if hurry is not None:
                hurry.clear()
            while time.monotonic() < deadline and any(c.process.poll() is None for c in alive):
                if hurry is not None and hurry.wait(0.02):
                    hurry.clear()
                    break
                time.sleep(0.01 if hurry is None else 0)
        for c in targets:
            if c.state == "running":
                c.process.wait()
                c.returncode = c.process.returncode
                if c.reader is not None:
                    c.reader.join(1.0)
                c.state = "exited"
