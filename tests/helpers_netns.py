"""Two network namespaces joined by a veth pair: "two hosts" inside one machine, for tests.

    with NetnsPair.create() as net:          # skips the test when not root / no `ip` / no netns
        router = net.a.popen([...])         # a process in namespace A (198.18.0.1)
        client = net.b.popen([...])         # a process in namespace B (198.18.0.2)
        net.cut()                           # take the link down (both ends)
        net.restore()                       # and up again

Addresses come from 198.18.0.0/15 (RFC 2544, benchmarking) only; the namespaces have no
route anywhere else, so nothing a test starts can reach a real network. Everything is torn
down on exit, also when the test fails: the processes started here (by their pid), then the
namespaces (which deletes the veth pair).

Run as a script, this file is also a tiny zenoh probe used inside a namespace:

    python tests/helpers_netns.py put --config planner.json5 --key mmpc/mm0/cmd --for-s 3
    python tests/helpers_netns.py sub --config logger.json5 --key 'mmpc/mm0/**' --for-s 3
    python tests/helpers_netns.py open --config intruder.json5     # exit 0 iff the session opens
    python tests/helpers_netns.py record --config operator.json5 --robot mm0 --topics cmd,joint_states \
        --out rec.jsonl --for-s 60                                  # table topics, one JSON line a sample

``put`` and ``sub`` print one line per sample (``sent <key> <n>``, ``got <key> <payload>``) and
``ready`` once the session is open.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

SUBNET_PREFIX = 24
ADDR_A = "198.18.0.1"
ADDR_B = "198.18.0.2"
HERE = Path(__file__).resolve()


def netns_unavailable() -> str | None:
    """Why namespaces cannot be used here (None if they can)."""
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root (CI runs as root)"
    if shutil.which("ip") is None:
        return "the 'ip' command (iproute2) is not installed"
    return None


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)} failed: {done.stderr.strip()}")
    return done


@dataclass
class Namespace:
    """One network namespace and the processes started in it."""

    name: str
    address: str
    veth: str
    procs: list[subprocess.Popen] = field(default_factory=list)

    def argv(self, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.name, *argv]

    def run(self, argv: list[str], timeout_s: float = 60.0, **kwargs) -> subprocess.CompletedProcess:
        return subprocess.run(self.argv(argv), capture_output=True, text=True, timeout=timeout_s, **kwargs)

    def popen(self, argv: list[str], *, log_path: Path | None = None, env: dict | None = None) -> subprocess.Popen:
        """Start ``argv`` in this namespace (output to ``log_path`` or a pipe); stopped at teardown."""
        out = open(log_path, "wb") if log_path is not None else subprocess.PIPE
        proc = subprocess.Popen(self.argv(argv), stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
        self.procs.append(proc)
        return proc

    def stop_all(self, timeout_s: float = 10.0) -> None:
        """SIGTERM, then SIGKILL, every process this namespace started (by pid)."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        for proc in self.procs:
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


class NetnsPair:
    """Namespaces A (198.18.0.1/24) and B (198.18.0.2/24) joined by one veth pair."""

    def __init__(self, tag: str | None = None) -> None:
        tag = tag or uuid.uuid4().hex[:6]
        self.a = Namespace(f"mmpc-{tag}-a", ADDR_A, f"mm{tag}a")
        self.b = Namespace(f"mmpc-{tag}-b", ADDR_B, f"mm{tag}b")
        self._created: list[str] = []

    @classmethod
    def create(cls, tag: str | None = None) -> "NetnsPair":
        """Create the pair; ``pytest.skip`` (with the reason) where namespaces are not available."""
        import pytest

        reason = netns_unavailable()
        if reason:
            pytest.skip(reason)
        pair = cls(tag)
        try:
            pair._setup()
        except RuntimeError as exc:
            pair.destroy()
            if "Operation not permitted" in str(exc) or "Permission denied" in str(exc):
                pytest.skip(f"cannot create network namespaces here: {exc}")
            raise
        return pair

    def _setup(self) -> None:
        for ns in (self.a, self.b):
            _ip("netns", "add", ns.name)
            self._created.append(ns.name)
        _ip("link", "add", self.a.veth, "type", "veth", "peer", "name", self.b.veth)
        for ns in (self.a, self.b):
            # a veth end created in the root namespace is moved into its namespace at once
            _ip("link", "set", ns.veth, "netns", ns.name)
            _ip("-n", ns.name, "link", "set", "lo", "up")
            _ip("-n", ns.name, "addr", "add", f"{ns.address}/{SUBNET_PREFIX}", "dev", ns.veth)
            _ip("-n", ns.name, "link", "set", ns.veth, "up")

    def cut(self) -> None:
        """Take the link down (B's end: A's end loses carrier, its address stays)."""
        _ip("-n", self.b.name, "link", "set", self.b.veth, "down")

    def restore(self) -> None:
        _ip("-n", self.b.name, "link", "set", self.b.veth, "up")

    def destroy(self) -> None:
        for ns in (self.a, self.b):
            ns.stop_all()
        for name in self._created:
            _ip("netns", "del", name, check=False)
        self._created.clear()
        # in case the veth was made but never moved into a namespace
        _ip("link", "del", self.a.veth, check=False)

    def __enter__(self) -> "NetnsPair":
        return self

    def __exit__(self, *exc) -> None:
        self.destroy()


# --------------------------------------------------------------------------- the probe
def probe_argv(*args: str) -> list[str]:
    """argv running this file's probe with this interpreter."""
    return [sys.executable, str(HERE), *args]


def _probe(argv: list[str] | None = None) -> int:
    import zenoh

    parser = argparse.ArgumentParser(prog="helpers_netns.py")
    parser.add_argument("action", choices=["open", "put", "sub", "record"])
    parser.add_argument("--config", required=True, help="zenoh JSON5 config file")
    parser.add_argument("--connect", action="append", help="override connect endpoints")
    parser.add_argument("--listen", action="append", help="override listen endpoints")
    parser.add_argument("--key", default="mmpc/mm0/cmd")
    parser.add_argument("--for-s", type=float, default=3.0)
    parser.add_argument("--period-s", type=float, default=0.05)
    parser.add_argument("--tag", default="probe", help="payload prefix of put")
    parser.add_argument("--robot", default="mm0", help="record: robot name")
    parser.add_argument("--topics", default="", help="record: comma-separated table topics")
    parser.add_argument("--out", help="record: the JSON-lines file")
    args = parser.parse_args(argv)
    import json

    conf = zenoh.Config.from_file(args.config)
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    try:
        session = zenoh.open(conf)
    except Exception as exc:
        print(f"open failed: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", flush=True)
        return 3
    try:
        print("ready", flush=True)
        end = time.monotonic() + args.for_s
        if args.action == "put":
            n = 0
            while time.monotonic() < end:
                n += 1
                session.put(args.key, f"{args.tag} {n}".encode())
                print(f"sent {args.key} {n}", flush=True)
                time.sleep(args.period_s)
        elif args.action == "sub":
            sub = session.declare_subscriber(args.key, zenoh.handlers.FifoChannel(10_000))
            while time.monotonic() < end:
                sample = sub.try_recv()
                if sample is None:
                    time.sleep(0.005)
                    continue
                print(f"got {sample.key_expr} {sample.payload.to_bytes().decode(errors='replace')}", flush=True)
            sub.undeclare()
        elif args.action == "record":
            _record(session, args, end)
    finally:
        session.close()
    return 0


def _record(session, args, end: float) -> None:
    """Every accepted sample of ``args.topics`` as ``{"topic", "stamp_ns", "arrival_ns", "gid", "msg"}``."""
    import json

    from mmpc.msgs import codec
    from mmpc.runtime.wire import Inbox

    inboxes = {n: Inbox(session, n, args.robot, depth=100_000, overflow="block") for n in args.topics.split(",") if n}
    with open(args.out, "a") as out:
        while time.monotonic() < end:
            busy = False
            for name, inbox in inboxes.items():
                while (rx := inbox.try_recv()) is not None:
                    busy = True
                    out.write(json.dumps({"topic": name, "stamp_ns": rx.stamp_ns or 0, "arrival_ns": rx.receive_ns,
                                          "gid": rx.gid.hex(), "msg": codec.to_plain(rx.msg)}) + "\n")
            out.flush()
            if not busy:
                time.sleep(0.002)


if __name__ == "__main__":
    sys.exit(_probe())
