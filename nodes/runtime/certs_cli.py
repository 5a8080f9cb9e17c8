"""``mmpc certs DIR``: a development CA, one certificate per identity, and their zenoh configs.

    mmpc certs ~/.config/mmpc/certs --router-address 198.18.0.1

writes into DIR (private keys mode 0600; never commit them):

- ``ca.pem`` / ``ca.key``: the deployment's CA (EC P-256). Keep ``ca.key`` off the robots
  once the certificates are made; anyone holding it can mint identities.
- ``<identity>.pem`` / ``<identity>.key`` for ``router``, ``plant``, ``estimator``,
  ``planner``, ``logger``, ``operator``: CN = the identity (what the router's ACL matches).
  The router's certificate also names its addresses (``subjectAltName``: ``127.0.0.1``,
  ``localhost`` and each ``--router-address``), which clients verify on connect.
- ``<identity>.json5``: the zenoh config of that process (TLS only, mTLS, scouting off); the
  router's listens on ``tls/127.0.0.1:7447`` and ``tls/<each address>:7447`` and carries the
  access-control list of :mod:`mmpc.runtime.security`; the others are clients of
  ``tls/127.0.0.1:7447`` (a launch file or ``--connect`` points a remote one elsewhere).

Needs the ``openssl`` command (OpenSSL >= 1.1.1).
"""
from __future__ import annotations

import argparse
import ipaddress
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from mmpc.errors import ConfigError, MmpcError
from mmpc.msgs import topics
from mmpc.runtime import security


class CertError(MmpcError, RuntimeError):
    """openssl is missing or refused to make a certificate."""


@dataclass
class PkiSpec:
    """What ``mmpc certs`` makes."""

    out_dir: Path
    identities: tuple[str, ...] = security.IDENTITIES
    router_addresses: list[str] = field(default_factory=list)  # IPs or DNS names clients dial the router at
    robots: tuple[str, ...] = (topics.DEFAULT_ROBOT,)
    port: int = security.DEFAULT_TLS_PORT
    days: int = 365  # validity of every certificate, days
    force: bool = False  # replace an existing CA and certificates


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("the 'openssl' command is not installed (apt-get install openssl)")
    done = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
        raise CertError(f"openssl {args[0]} failed: {last}")


def _san(names: list[str]) -> str:
    out = []
    for name in names:
        try:
            ipaddress.ip_address(name)
            out.append(f"IP:{name}")
        except ValueError:
            out.append(f"DNS:{name}")
    return ",".join(dict.fromkeys(out))


def _private(path: Path) -> None:
    os.chmod(path, 0o600)


def make_ca(out_dir: Path, days: int) -> None:
    """``ca.pem`` + ``ca.key``: a self-signed CA allowed to sign certificates, nothing else."""
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
             "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days), "-subj", "/CN=mmpc-dev-ca",
             "-addext", "basicConstraints=critical,CA:TRUE,pathlen:0",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=out_dir)
    _private(out_dir / "ca.key")


def make_identity(out_dir: Path, identity: str, alt_names: list[str], days: int,
                  ca_cert: str = "ca.pem", ca_key: str = "ca.key") -> None:
    """``<identity>.pem`` + ``<identity>.key`` signed by the CA; CN = identity; usable as TLS client and server."""
    if not identity or not all(c.isalnum() or c in "_-." for c in identity):
        raise ConfigError(f"identity '{identity}' is invalid (expected letters, digits, '_', '-' or '.')")
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        ext = Path(tmp) / "ext.cnf"
        ext.write_text("basicConstraints=critical,CA:FALSE\n"
                       "keyUsage=critical,digitalSignature,keyEncipherment\n"
                       "extendedKeyUsage=serverAuth,clientAuth\n"
                       f"subjectAltName={_san(alt_names or [identity])}\n")
        csr = Path(tmp) / "req.csr"
        _openssl("req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                 "-keyout", f"{identity}.key", "-out", str(csr), "-subj", f"/CN={identity}", cwd=out_dir)
        _private(out_dir / f"{identity}.key")
        _openssl("x509", "-req", "-in", str(csr), "-CA", ca_cert, "-CAkey", ca_key,
                 "-set_serial", str(secrets.randbits(120)), "-days", str(days), "-out", f"{identity}.pem",
                 "-extfile", str(ext), cwd=out_dir)


def make_pki(spec: PkiSpec) -> list[Path]:
    """Make the CA, the certificates and the zenoh configs of ``spec``; the files written."""
    out = Path(spec.out_dir).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    unknown = [i for i in spec.identities if i not in security.IDENTITIES]
    if unknown:
        raise ConfigError(f"identities {unknown} are unknown to the ACL (expected some of: {', '.join(security.IDENTITIES)})")
    if (out / "ca.pem").exists() and not spec.force:
        raise ConfigError(f"{out / 'ca.pem'}: a CA already exists (use --force to replace it and every certificate)")
    make_ca(out, spec.days)
    written = [out / "ca.pem", out / "ca.key"]
    router_names = ["127.0.0.1", "localhost", *spec.router_addresses]
    listen = [f"tls/{_host(a)}:{spec.port}" for a in ["127.0.0.1", *spec.router_addresses] if _is_ip(a)]
    for ident in spec.identities:
        make_identity(out, ident, router_names if ident == security.ROUTER else [ident], spec.days)
        params = security.SecurityParams(certs_dir=str(out), identity=ident, robots=tuple(spec.robots))
        if ident == security.ROUTER:
            conf = security.zenoh_config_dict(params, "router", listen=list(dict.fromkeys(listen)))
        else:
            conf = security.zenoh_config_dict(params, "client", connect=[f"tls/127.0.0.1:{spec.port}"])
        written += [out / f"{ident}.pem", out / f"{ident}.key",
                    security.write_zenoh_config(out / f"{ident}.json5", conf)]
    return written


def _is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
        return True
    except ValueError:
        return False


def _host(addr: str) -> str:
    return f"[{addr}]" if ":" in addr else addr


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out_dir", metavar="DIR", help="directory to write the CA, certificates and zenoh configs into")
    parser.add_argument("--router-address", action="append", default=[], metavar="IP|NAME",
                        help="an address the other host dials the router at (repeatable; goes into the "
                             "router certificate; IPs also become listen endpoints)")
    parser.add_argument("--identity", action="append", metavar="NAME",
                        help=f"make only these identities (repeatable; default all: {', '.join(security.IDENTITIES)})")
    parser.add_argument("--robot", action="append", metavar="NAME", help="robot names the ACL serves (default mm0)")
    parser.add_argument("--port", type=int, default=security.DEFAULT_TLS_PORT, help="router TLS port (default 7447)")
    parser.add_argument("--days", type=int, default=365, help="certificate validity, days (default 365)")
    parser.add_argument("--force", action="store_true", help="replace an existing CA and certificates in DIR")


def run(args: argparse.Namespace) -> int:
    spec = PkiSpec(out_dir=Path(args.out_dir), identities=tuple(args.identity or security.IDENTITIES),
                   router_addresses=list(args.router_address), robots=tuple(args.robot or [topics.DEFAULT_ROBOT]),
                   port=args.port, days=args.days, force=args.force)
    written = make_pki(spec)
    print(f"mmpc certs: wrote {len(written)} files to {Path(spec.out_dir).expanduser().resolve()} "
          f"(private keys *.key are mode 0600: never commit them; keep ca.key off the robots)")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="mmpc certs")
    add_arguments(p)
    sys.exit(run(p.parse_args()))
