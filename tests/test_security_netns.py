"""Two hosts in network namespaces: the robot's router in A (198.18.0.1), a remote peer in B.

Checks what a shared network would try: the planner's identity reaches the robot over mTLS,
another identity's commands are dropped at the router, a peer without a certificate of the
deployment's CA cannot connect, and a router certificate that does not name the address the
client dialled is refused (``verify_name_on_connect``).
"""
from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest

from helpers_netns import ADDR_A, NetnsPair, probe_argv
from mmpc.runtime import certs_cli
from mmpc.runtime.testing import mmpc_command

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(shutil.which("openssl") is None, reason="the openssl command is not installed")]

PORT = 7447
REMOTE = f"tls/{ADDR_A}:{PORT}"


def _pki(out: Path, *addresses: str) -> Path:
    args = ["certs", str(out), "--days", "2"]
    for a in addresses:
        args += ["--router-address", a]
    done = subprocess.run(mmpc_command(*args), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return out


def _wait_line(proc: subprocess.Popen, prefix: str, timeout_s: float = 20.0) -> str:
    """Read ``proc``'s stdout until a line starting with ``prefix`` (RuntimeError if it ends first)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline().decode(errors="replace")
        if line.startswith(prefix):
            return line
        if not line and proc.poll() is not None:
            raise RuntimeError(f"process ended ({proc.returncode}) before '{prefix}'")
    raise TimeoutError(f"no line '{prefix}' within {timeout_s} s")


def _start_router(net: NetnsPair, pki: Path, tmp: Path) -> subprocess.Popen:
    router = net.a.popen(mmpc_command("router", "--zenoh-config", str(pki / "router.json5"),
                                      "--listen", f"tls/127.0.0.1:{PORT}", "--listen", REMOTE),
                         log_path=tmp / "router.log")
    deadline = time.monotonic() + 20
    while net.a.run(["ss", "-Htln", f"sport = :{PORT}"]).stdout.count("LISTEN") < 2:
        assert router.poll() is None, (tmp / "router.log").read_text()
        assert time.monotonic() < deadline, "router not listening"
        time.sleep(0.1)
    return router


@pytest.fixture
def net():
    pair = NetnsPair.create()
    yield pair
    pair.destroy()


def test_across_hosts_only_the_planner_commands_and_strangers_cannot_connect(net, tmp_path):
    pki = _pki(tmp_path / "pki", ADDR_A)
    foreign = tmp_path / "foreign"  # another CA, and a certificate it signed for "planner"
    foreign.mkdir()
    certs_cli.make_ca(foreign, days=2)
    certs_cli.make_identity(foreign, "planner", ["planner"], days=2)
    _start_router(net, pki, tmp_path)
    listener = net.a.popen(probe_argv("sub", "--config", str(pki / "logger.json5"), "--key", "mmpc/mm0/**",
                                      "--for-s", "12"))
    _wait_line(listener, "ready")

    # a foreign certificate named "planner" does not get a session at all
    foreign_conf = tmp_path / "foreign.json5"
    foreign_conf.write_text((pki / "planner.json5").read_text()
                            .replace(str(pki / "planner.pem"), str(foreign / "planner.pem"))
                            .replace(str(pki / "planner.key"), str(foreign / "planner.key")))
    done = net.b.run(probe_argv("open", "--config", str(foreign_conf), "--connect", REMOTE, "--for-s", "0"))
    assert done.returncode == 3 and "open failed" in done.stdout, done.stdout + done.stderr

    # the estimator's identity is valid but may not command: its samples are dropped
    impostor = net.b.run(probe_argv("put", "--config", str(pki / "estimator.json5"), "--connect", REMOTE,
                                    "--key", "mmpc/mm0/cmd", "--tag", "impostor", "--for-s", "1.5"))
    assert impostor.returncode == 0 and "sent mmpc/mm0/cmd" in impostor.stdout, impostor.stdout + impostor.stderr
    planner = net.b.run(probe_argv("put", "--config", str(pki / "planner.json5"), "--connect", REMOTE,
                                   "--key", "mmpc/mm0/cmd", "--tag", "planner", "--for-s", "1.5"))
    assert planner.returncode == 0, planner.stdout + planner.stderr
    got = _wait_line(listener, "got mmpc/mm0/cmd planner")
    listener.terminate()
    rest = got + listener.stdout.read().decode(errors="replace")
    assert "impostor" not in rest
    assert rest.count("got mmpc/mm0/cmd planner") >= 10


def test_a_router_certificate_must_name_the_address_dialled(net, tmp_path):
    pki = _pki(tmp_path / "pki")  # the router's certificate names only 127.0.0.1 / localhost
    _start_router(net, pki, tmp_path)
    done = net.b.run(probe_argv("open", "--config", str(pki / "planner.json5"), "--connect", REMOTE, "--for-s", "0"))
    assert done.returncode == 3 and "open failed" in done.stdout, done.stdout + done.stderr
    # control: the same client without the name check gets in (so the refusal was the name)
    lax = tmp_path / "planner-lax.json5"
    lax.write_text((pki / "planner.json5").read_text().replace('"verify_name_on_connect": true',
                                                               '"verify_name_on_connect": false'))
    done = net.b.run(probe_argv("open", "--config", str(lax), "--connect", REMOTE, "--for-s", "0"))
    assert done.returncode == 0, done.stdout + done.stderr
    # and inside A, dialling an address the certificate names, the checked client gets in too
    done = net.a.run(probe_argv("open", "--config", str(pki / "planner.json5"), "--for-s", "0"))
    assert done.returncode == 0, done.stdout + done.stderr
