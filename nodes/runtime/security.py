"""Multi-host security: zenoh over TLS with mutual authentication, and an access-control list.

A deployment on a shared network runs one router (on the robot's host) and every node as a
client of it. Nothing speaks plain TCP: every link is TLS, and both ends show a certificate
signed by the deployment's CA (mTLS). A process's **identity** is the common name (CN) of its
certificate: ``router``, ``plant``, ``estimator``, ``planner``, ``logger`` or ``operator``
(the launcher or a person's tools: the ``reference`` goal).

The router enforces the access-control list (zenoh ``access_control``, default **deny**):

- every known identity may subscribe to, query and receive every topic of its robot
  (``mmpc/<robot>/**``) and see the nodes' liveliness tokens;
- an identity may ``put`` only the topics whose ``publisher`` column in the topic table
  (:mod:`mmpc.msgs.topics`) names it: ``cmd`` only from ``planner``, the measurements only
  from ``plant``, ``robot_state`` only from ``estimator``, ...; ``diagnostics`` and ``events``
  from any of them; latched topics may be answered (queryable, reply) only by their publisher;
- an identity may declare only its own liveliness tokens (``mmpc/<robot>/@node/<identity>*``);
- everything else (deletes, the zenoh admin space ``@/**``, other key spaces, the test-only
  ``bench/*`` topics, unknown identities) is denied.

Samples an identity may not publish are dropped at the router and never reach a subscriber.
This module only builds the zenoh config fragments (plain dicts) from a small typed config;
certificates are made by ``mmpc certs`` (:mod:`mmpc.runtime.certs_cli`).
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Literal

from mmpc.errors import ConfigError
from mmpc.msgs import topics

ROUTER = "router"
#: The node identities, named after the node types that run under them.
NODE_IDENTITIES: tuple[str, ...] = ("plant", "estimator", "planner", "logger")
#: The launcher and a person's tools (reference goals, events).
OPERATOR = "operator"
#: Every identity the access-control list knows; a certificate with another CN gets nothing.
IDENTITIES: tuple[str, ...] = (ROUTER, *NODE_IDENTITIES, OPERATOR)

#: The topic table's ``publisher`` text -> the identities allowed to publish that topic.
#: Topics whose publisher is not here (the tests' ``bench/*``) may not be published at all.
_PUBLISHER_IDENTITIES: dict[str, tuple[str, ...]] = {
    **{name: (name,) for name in NODE_IDENTITIES},
    "user / launcher": (OPERATOR,),
    "any": (*NODE_IDENTITIES, OPERATOR),
    "every node": (*NODE_IDENTITIES, OPERATOR),
}
_TEST_ONLY_PREFIX = "bench/"

DEFAULT_TLS_PORT = 7447
Role = Literal["router", "client"]


def publishers(topic: topics.Topic) -> tuple[str, ...]:
    """The identities that may publish ``topic`` (from its row of the topic table)."""
    if topic.publisher in _PUBLISHER_IDENTITIES:
        return _PUBLISHER_IDENTITIES[topic.publisher]
    if topic.name.startswith(_TEST_ONLY_PREFIX):
        return ()
    raise ConfigError(f"topic '{topic.name}': publisher '{topic.publisher}' has no identity in "
                      f"mmpc.runtime.security (expected one of: {', '.join(_PUBLISHER_IDENTITIES)})")


def topics_of(identity: str) -> list[str]:
    """The topic names ``identity`` may publish, in table order."""
    return [t.name for t in topics.TOPICS.values() if identity in publishers(t)]


@dataclass(frozen=True)
class CertPaths:
    """Where one identity's TLS material is: ``<certs_dir>/ca.pem``, ``<identity>.pem``, ``<identity>.key``."""

    certs_dir: Path
    identity: str

    @property
    def ca(self) -> Path:
        return self.certs_dir / "ca.pem"

    @property
    def certificate(self) -> Path:
        return self.certs_dir / f"{self.identity}.pem"

    @property
    def private_key(self) -> Path:
        return self.certs_dir / f"{self.identity}.key"

    def check(self) -> "CertPaths":
        """Raise ConfigError naming the first missing file (run ``mmpc certs`` to make them)."""
        for path in (self.ca, self.certificate, self.private_key):
            if not path.is_file():
                raise ConfigError(f"{path}: missing TLS file for identity '{self.identity}' "
                                  f"(make it with: mmpc certs {self.certs_dir})")
        return self


@dataclass
class SecurityParams:
    """How one process joins a secured deployment."""

    certs_dir: str  # directory with ca.pem and <identity>.pem / <identity>.key (made by `mmpc certs`)
    identity: str  # this process's certificate common name, one of IDENTITIES
    robots: tuple[str, ...] = (topics.DEFAULT_ROBOT,)  # robots the router's ACL serves
    verify_name_on_connect: bool = True  # a client checks the router's certificate names its address

    def paths(self) -> CertPaths:
        if self.identity not in IDENTITIES:
            raise ConfigError(f"security identity '{self.identity}' is unknown (expected one of: {', '.join(IDENTITIES)})")
        return CertPaths(Path(self.certs_dir).expanduser().resolve(), self.identity)


def tls_fragment(params: SecurityParams) -> dict:
    """``transport.link.tls``: present our certificate on both sides of a link, require the peer's (mTLS)."""
    p = params.paths().check()
    return {
        "root_ca_certificate": str(p.ca),  # only certificates signed by this CA are accepted
        "enable_mtls": True,  # the listening side asks for and verifies the client's certificate
        "listen_certificate": str(p.certificate),
        "listen_private_key": str(p.private_key),
        "connect_certificate": str(p.certificate),
        "connect_private_key": str(p.private_key),
        "verify_name_on_connect": params.verify_name_on_connect,
    }


def acl_fragment(robots: Iterable[str] = (topics.DEFAULT_ROBOT,), identities: Iterable[str] = IDENTITIES) -> dict:
    """``access_control`` for the router: default deny, each identity publishes only its own topics."""
    robots = [topics.check_robot_name(r) for r in robots]
    identities = list(identities)
    members = [i for i in identities if i != ROUTER]
    data_keys = [topics.robot_prefix(r) for r in robots]  # mmpc/<robot>/**
    token_keys = [f"{topics.PREFIX}/{r}/{topics.NODE_TOKEN_CHUNK}/**" for r in robots]  # @node is verbatim
    rules = [
        # reading is open to every known identity: subscribe, query, liveliness, and delivery out
        {"id": "read", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": data_keys + token_keys},
        {"id": "deliver", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "declare_queryable", "reply", "liveliness_token"],
         "key_exprs": data_keys + token_keys},
    ]
    policies = [{"id": "read", "rules": ["read", "deliver"], "subjects": ["members"]}]
    subjects = [{"id": "members", "cert_common_names": members}]
    for ident in members:
        names = topics_of(ident)
        latched = [n for n in names if topics.TOPICS[n].latched]
        own = [f"{topics.PREFIX}/{r}/{topics.NODE_TOKEN_CHUNK}/{ident}$*" for r in robots]
        rule_ids = [f"token:{ident}"]
        rules.append({"id": f"token:{ident}", "permission": "allow", "flows": ["ingress"],
                      "messages": ["liveliness_token"], "key_exprs": own})
        if names:
            rules.append({"id": f"put:{ident}", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                          "key_exprs": [topics.key(n, r) for r in robots for n in names]})
            rule_ids.append(f"put:{ident}")
        if latched:
            rules.append({"id": f"latched:{ident}", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_queryable", "reply"],
                          "key_exprs": [topics.key(n, r) for r in robots for n in latched]})
            rule_ids.append(f"latched:{ident}")
        subjects.append({"id": ident, "cert_common_names": [ident]})
        policies.append({"id": ident, "rules": rule_ids, "subjects": [ident]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def zenoh_config_dict(params: SecurityParams, role: Role, *, listen: list[str] | None = None,
                      connect: list[str] | None = None) -> dict:
    """A whole zenoh config for one secured process (JSON-serialisable; JSON is valid JSON5).

    ``role="router"``: router mode, listens on ``listen`` (default ``tls/127.0.0.1:7447``),
    carries the ACL. ``role="client"``: client mode, connects to ``connect`` (default
    ``tls/127.0.0.1:7447``), listens on nothing. Both: TLS is the only protocol, scouting off.
    """
    local = f"tls/127.0.0.1:{DEFAULT_TLS_PORT}"
    for ep in (listen or []) + (connect or []):
        if not ep.startswith("tls/"):
            raise ConfigError(f"endpoint '{ep}': a secured deployment speaks TLS only (expected tls/<host>:<port>)")
    conf: dict = {
        "mode": "router" if role == "router" else "client",
        "connect": {"endpoints": [] if role == "router" and connect is None else list(connect or [local])},
        "listen": {"endpoints": list(listen or [local]) if role == "router" else []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}, "delay": 0},
        "transport": {"link": {"protocols": ["tls"], "tls": tls_fragment(params)}},
    }
    if role == "router":
        conf["access_control"] = acl_fragment(params.robots)
    return conf


def resolve_certs_dir(certs_dir: str, base_dir: Path | None = None) -> Path:
    """``certs_dir`` of a launch file: ``~`` and ``$VARS`` expanded, relative paths from ``base_dir``."""
    text = os.path.expandvars(os.path.expanduser(certs_dir))
    if "$" in text:
        raise ConfigError(f"security.certs_dir '{certs_dir}': environment variable not set")
    path = Path(text)
    return (path if path.is_absolute() or base_dir is None else base_dir / path).resolve()


def config_file_for(certs_dir: Path, identity: str, robot: str = topics.DEFAULT_ROBOT) -> str:
    """Write and return ``<certs_dir>/zenoh-<robot>-<identity>.json5``: the zenoh config of
    ``identity`` on this host (its paths resolved here; the router's ACL for ``robot``). The
    launcher passes it as ``--zenoh-config``; endpoints come from the launch file."""
    params = SecurityParams(str(certs_dir), identity, robots=(topics.check_robot_name(robot),))
    role: Role = "router" if identity == ROUTER else "client"
    conf = zenoh_config_dict(params, role)
    conf["connect"]["endpoints"], conf["listen"]["endpoints"] = [], []  # the launcher's --connect / --listen
    return str(write_zenoh_config(Path(certs_dir) / f"zenoh-{robot}-{identity}.json5", conf))


def write_zenoh_config(path: str | Path, conf: dict) -> Path:
    """Write ``conf`` as a zenoh JSON5 file (plain JSON with a header comment)."""
    path = Path(path)
    header = "// mmpc secured zenoh config (written by `mmpc certs`; see mmpc.runtime.security)\n"
    path.write_text(header + json.dumps(conf, indent=2) + "\n")
    return path


__all__ = ["IDENTITIES", "NODE_IDENTITIES", "OPERATOR", "ROUTER", "SecurityParams", "CertPaths", "publishers",
           "topics_of", "tls_fragment", "acl_fragment", "zenoh_config_dict", "write_zenoh_config", "resolve_certs_dir",
           "config_file_for"]
