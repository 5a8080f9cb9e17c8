"""Small helpers to start mmpc processes and wait for them (launcher, fixtures, benchmarks)."""
from __future__ import annotations

import socket
import sys
import time
from typing import Callable


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(host: str, port: int, timeout_s: float, alive: Callable[[], bool] = lambda: True) -> bool:
    """True once something accepts TCP connections on host:port (False on timeout or death)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and alive():
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.02)
    return False


def mmpc_command(*args: str) -> list[str]:
    """argv running ``mmpc ARGS`` with this interpreter (no reliance on PATH)."""
    return [sys.executable, "-m", "mmpc.cli", *args]


def node_command(kind: str, *args: str) -> list[str]:
    """argv running ``mmpc node KIND ARGS`` that exits 0 on a signal even while starting up."""
    return [sys.executable, "-m", "mmpc.runtime.node_main", kind, *args]
