"""The default configuration exposes nothing beyond the machine.

The sockets of running processes are read from ``/proc`` (each ``/proc/<pid>/fd`` link
``socket:[inode]`` looked up in ``/proc/<pid>/net/{tcp,tcp6,udp,udp6}``): a listening TCP
socket or a bound UDP socket must be on 127.0.0.1, and nothing may sit on the zenoh
scouting port 7446 (multicast 224.0.0.224).

Where network namespaces are available the processes run in a fresh one with **no option
at all** (``mmpc router``, ``mmpc node ...``), so what is checked is the shipped default,
and nothing else in the namespace can be mistaken for them.
"""
from __future__ import annotations

import ipaddress
import os
import socket
import struct
import time
from pathlib import Path

import pytest

from helpers_netns import netns_unavailable
from mmpc.runtime.testing import mmpc_command

SCOUTING_PORT = 7446
TCP_LISTEN = "0A"


def _addr(hex_addr: str) -> tuple[str, int]:
    """``0100007F:1D27`` (or the IPv6 form) -> ("127.0.0.1", 7463)."""
    host, port = hex_addr.split(":")
    raw = bytes.fromhex(host)
    if len(raw) == 4:
        ip = socket.inet_ntop(socket.AF_INET, raw[::-1])
    else:  # four little-endian 32-bit words
        ip = socket.inet_ntop(socket.AF_INET6, b"".join(struct.pack(">I", w) for w in struct.unpack("<4I", raw)))
    return ip, int(port, 16)


def sockets_of(pid: int) -> list[tuple[str, str, int, str]]:
    """``(proto, ip, port, state)`` of every inet socket process ``pid`` holds."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                ip, port = _addr(f[1])
                out.append((proto, ip, port, f[3]))
    return out


def exposed(socks: list[tuple[str, str, int, str]]) -> list[str]:
    """The sockets reachable from beyond the machine, or on the scouting port."""
    bad = []
    for proto, ip, port, state in socks:
        receiving = proto.startswith("udp") or state == TCP_LISTEN
        addr = ipaddress.ip_address(ip)
        if addr.version == 6 and addr.ipv4_mapped is not None:
            addr = addr.ipv4_mapped
        if (receiving and not addr.is_loopback) or port == SCOUTING_PORT:
            bad.append(f"{proto} {ip}:{port} state {state}")
    return bad


def test_the_socket_reader_sees_what_it_should():
    """The checker itself: a socket on 0.0.0.0 is flagged, one on 127.0.0.1 is not."""
    with socket.socket() as wide, socket.socket() as local, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        wide.bind(("0.0.0.0", 0))
        wide.listen()
        local.bind(("127.0.0.1", 0))
        local.listen()
        udp.bind(("127.0.0.1", 0))
        mine = sockets_of(os.getpid())
        assert ("tcp", "0.0.0.0", wide.getsockname()[1], TCP_LISTEN) in mine
        assert ("tcp", "127.0.0.1", local.getsockname()[1], TCP_LISTEN) in mine
        assert exposed([s for s in mine if s[2] in (wide.getsockname()[1], local.getsockname()[1],
                                                    udp.getsockname()[1])]) == [f"tcp 0.0.0.0:{wide.getsockname()[1]} state 0A"]


def _wait_sockets(pid: int, predicate, timeout_s: float = 60.0) -> list:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        socks = sockets_of(pid)
        if predicate(socks):
            return socks
        time.sleep(0.1)
    raise TimeoutError(f"process {pid}: sockets {sockets_of(pid)}")


def _listens(socks) -> bool:
    return any(s[3] == TCP_LISTEN for s in socks)


def _connected(socks) -> bool:
    return any(s[0].startswith("tcp") and s[3] == "01" for s in socks)  # ESTABLISHED


def test_router_and_nodes_with_fixture_endpoints_stay_on_loopback(zenoh_router, start_node):
    """What the test fixtures start (explicit 127.0.0.1 endpoints, otherwise defaults)."""
    nodes = [start_node("echo"), start_node("talker", params={"rate_hz": 20.0})]
    assert exposed(_wait_sockets(zenoh_router.pid, _listens)) == []
    for node in nodes:
        assert exposed(_wait_sockets(node.pid, _connected)) == []


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["echo", "plant"])
def test_defaults_expose_nothing_in_a_fresh_namespace(tmp_path, kind):
    """``mmpc router`` and ``mmpc node KIND`` with no endpoint option, alone in a namespace."""
    reason = netns_unavailable()
    if reason:
        pytest.skip(reason)
    from helpers_netns import Namespace, _ip
    import uuid

    ns = Namespace(f"mmpc-{uuid.uuid4().hex[:6]}-x", "", "")
    _ip("netns", "add", ns.name)
    try:
        _ip("-n", ns.name, "link", "set", "lo", "up")
        router = ns.popen(mmpc_command("router"), log_path=tmp_path / "router.log")
        node = ns.popen(mmpc_command("node", kind), log_path=tmp_path / f"{kind}.log")
        router_socks = _wait_sockets(router.pid, _listens)
        node_socks = _wait_sockets(node.pid, _connected)
        assert exposed(router_socks) == [], router_socks
        assert exposed(node_socks) == [], node_socks
        assert ("tcp", "127.0.0.1", 7447, TCP_LISTEN) in router_socks
        # the namespace as a whole, as `ss` shows it: only the router's loopback listener
        rows = [line.split() for line in ns.run(["ss", "-Hlntu"]).stdout.splitlines() if line.strip()]
        assert [r[4] for r in rows] == ["127.0.0.1:7447"], rows  # Netid State Recv-Q Send-Q Local Peer
        assert node.poll() is None and router.poll() is None, (tmp_path / f"{kind}.log").read_text()
    finally:
        ns.stop_all()
        _ip("netns", "del", ns.name, check=False)
