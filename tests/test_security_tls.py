"""Multi-host security: mTLS and the router's access-control list, tried with real zenoh sessions.

Certificates are made here, in a temporary directory, by ``mmpc certs`` (openssl); a second
CA and a self-signed certificate play the intruders. The router is ``mmpc router`` with the
``router.json5`` that ``mmpc certs`` wrote; the clients are sessions of this process opened
with the other identities' configs.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from mmpc.errors import ConfigError
from mmpc.msgs import topics
from mmpc.runtime import certs_cli, security
from mmpc.runtime.testing import free_port, mmpc_command, wait_for_port, _Process

ROBOT = topics.DEFAULT_ROBOT
needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="the openssl command is not installed")


# --------------------------------------------------------------------------- the ACL, as data
def _policies_allowing(acl: dict, message: str, key: str) -> set[str]:
    """Identities (cert CNs) given an ingress ``message`` on exactly ``key`` by some allow rule."""
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    out: set[str] = set()
    for pol in acl["policies"]:
        for rid in pol["rules"]:
            rule = rules[rid]
            if (rule["permission"] == "allow" and message in rule["messages"] and "ingress" in rule["flows"]
                    and (key in rule["key_exprs"] or f"{topics.PREFIX}/{ROBOT}/**" in rule["key_exprs"])):
                for sid in pol["subjects"]:
                    out.update(subjects[sid]["cert_common_names"])
    return out


def test_only_the_planner_may_publish_commands():
    acl = security.acl_fragment([ROBOT])
    assert acl["default_permission"] == "deny"
    assert _policies_allowing(acl, "put", topics.key("cmd", ROBOT)) == {"planner"}


@pytest.mark.parametrize("name", ["joint_states", "base_pose_fix", "clock", "ground_truth/base_pose",
                                  "ground_truth/ee_pose", "robot_description"])
def test_only_the_plant_may_publish_measurements(name):
    assert _policies_allowing(security.acl_fragment([ROBOT]), "put", topics.key(name, ROBOT)) == {"plant"}


def test_estimates_come_only_from_the_estimator_and_anyone_may_report():
    acl = security.acl_fragment([ROBOT])
    for name in ("robot_state", "odom", "ee_pose", "tf", "tf_static"):
        assert _policies_allowing(acl, "put", topics.key(name, ROBOT)) == {"estimator"}, name
    everyone = {"plant", "estimator", "planner", "logger", "operator"}
    for name in ("diagnostics", "events"):
        assert _policies_allowing(acl, "put", topics.key(name, ROBOT)) == everyone, name
    assert _policies_allowing(acl, "put", topics.key("reference", ROBOT)) == {"operator"}
    # test traffic, deletes and the admin space: nobody
    assert _policies_allowing(acl, "put", topics.key("bench/ping", ROBOT)) == set()
    assert _policies_allowing(acl, "delete", topics.key("cmd", ROBOT)) == set()
    assert not any("@/**" in r["key_exprs"] or "**" in r["key_exprs"] for r in acl["rules"])


def test_latched_topics_are_answered_only_by_their_publisher():
    acl = security.acl_fragment([ROBOT])
    assert _policies_allowing(acl, "declare_queryable", topics.key("robot_description", ROBOT)) == {"plant"}
    assert _policies_allowing(acl, "reply", topics.key("tf_static", ROBOT)) == {"estimator"}
    assert _policies_allowing(acl, "declare_queryable", topics.key("cmd", ROBOT)) == set()


def test_every_table_topic_has_a_known_publisher():
    for t in topics.TOPICS.values():
        who = security.publishers(t)
        assert set(who) <= set(security.IDENTITIES)
        assert bool(who) != t.name.startswith("bench/"), t.name


def test_configs_refuse_plain_tcp_and_missing_files(tmp_path):
    params = security.SecurityParams(certs_dir=str(tmp_path), identity="planner")
    with pytest.raises(ConfigError, match="planner|ca.pem"):
        security.tls_fragment(params)
    with pytest.raises(ConfigError, match="TLS only"):
        security.zenoh_config_dict(params, "client", connect=["tcp/198.18.0.1:7447"])
    with pytest.raises(ConfigError, match="unknown"):
        security.SecurityParams(certs_dir=str(tmp_path), identity="root").paths()


# --------------------------------------------------------------------------- certificates
def _make_foreign(out: Path, cn: str) -> Path:
    """A CA unknown to the deployment, and a certificate with CN ``cn`` it signed (in ``out``)."""
    out.mkdir(parents=True, exist_ok=True)
    certs_cli.make_ca(out, days=2)
    certs_cli.make_identity(out, cn, ["127.0.0.1", "localhost"], days=2)
    return out


def _read_conf(path: Path) -> dict:
    """A JSON5 file written by ``mmpc certs`` (JSON after one comment line)."""
    return json.loads(path.read_text().split("\n", 1)[1])


def _client_conf(pki: Path, identity: str, endpoint: str, *, certs_dir: Path | None = None,
                 root_ca: Path | None = None) -> zenoh.Config:
    """The client config ``mmpc certs`` wrote for ``identity``, pointed at ``endpoint``
    (optionally with the key and certificate of ``certs_dir`` instead)."""
    conf = _read_conf(pki / f"{identity}.json5" if (pki / f"{identity}.json5").exists() else pki / "planner.json5")
    tls = conf["transport"]["link"]["tls"]
    if certs_dir is not None:
        for side in ("listen", "connect"):
            tls[f"{side}_certificate"] = str(certs_dir / f"{identity}.pem")
            tls[f"{side}_private_key"] = str(certs_dir / f"{identity}.key")
    if root_ca is not None:
        tls["root_ca_certificate"] = str(root_ca)
    conf["connect"]["endpoints"] = [endpoint]
    return zenoh.Config.from_json5(json.dumps(conf))


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    if shutil.which("openssl") is None:
        pytest.skip("the openssl command is not installed")
    out = tmp_path_factory.mktemp("pki")
    done = subprocess.run(mmpc_command("certs", str(out), "--router-address", "198.18.0.1", "--days", "2"),
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    # a certificate the deployment's CA signed for an identity the ACL does not know
    certs_cli.make_identity(out, "stranger", ["stranger"], days=2)
    _make_foreign(out / "foreign", "planner")
    return out


@pytest.fixture(scope="module")
def tls_router(pki, tmp_path_factory):
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    router = _Process(mmpc_command("router", "--zenoh-config", str(pki / "router.json5"), "--listen", endpoint),
                      tmp_path_factory.mktemp("router") / "router.log")
    if not wait_for_port("127.0.0.1", port, 20.0, router.alive):
        router.stop()
        raise RuntimeError(f"TLS router did not start: {router.output()[-2000:]}")
    router.endpoint = endpoint
    yield router
    assert router.stop() == 0


def test_certs_are_private_and_name_their_identity(pki):
    for ident in security.IDENTITIES:
        assert (pki / f"{ident}.key").stat().st_mode & 0o077 == 0, ident
        subject = subprocess.run(["openssl", "x509", "-in", str(pki / f"{ident}.pem"), "-noout", "-subject"],
                                 capture_output=True, text=True, check=True).stdout
        assert subject.replace(" ", "").strip().endswith(f"CN={ident}"), subject
        verify = subprocess.run(["openssl", "verify", "-CAfile", str(pki / "ca.pem"), str(pki / f"{ident}.pem")],
                                capture_output=True, text=True)
        assert verify.returncode == 0, verify.stderr
    san = subprocess.run(["openssl", "x509", "-in", str(pki / "router.pem"), "-noout", "-ext", "subjectAltName"],
                         capture_output=True, text=True, check=True).stdout
    assert "IP Address:198.18.0.1" in san and "IP Address:127.0.0.1" in san
    with pytest.raises(ConfigError, match="already exists"):
        certs_cli.make_pki(certs_cli.PkiSpec(out_dir=pki))


# --------------------------------------------------------------------------- live sessions
class Sessions:
    """Client sessions by identity, closed at the end."""

    def __init__(self, pki: Path, endpoint: str) -> None:
        self.pki, self.endpoint, self.open_ = pki, endpoint, []

    def __call__(self, identity: str, **kwargs) -> zenoh.Session:
        session = zenoh.open(_client_conf(self.pki, identity, self.endpoint, **kwargs))
        self.open_.append(session)
        return session

    def close(self) -> None:
        for s in self.open_:
            s.close()


@pytest.fixture
def sessions(pki, tls_router):
    s = Sessions(pki, tls_router.endpoint)
    yield s
    s.close()


def _drain_until(sub, marker: bytes, timeout_s: float = 10.0) -> list[bytes]:
    """Payloads received until ``marker`` arrives (then a short grace to catch stragglers)."""
    got: list[bytes] = []
    deadline = time.monotonic() + timeout_s
    while marker not in got:
        if time.monotonic() > deadline:
            raise TimeoutError(f"marker {marker!r} never arrived; got {got[:5]}")
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.005)
            continue
        got.append(sample.payload.to_bytes())
    time.sleep(0.3)
    while (sample := sub.try_recv()) is not None:
        got.append(sample.payload.to_bytes())
    return got


def _wait_routed(pub_session, sub, key: str, timeout_s: float = 10.0) -> None:
    """Put probes from an authorised publisher until the subscription is routed end to end."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub_session.put(key, b"warmup")
        time.sleep(0.05)
        if sub.try_recv() is not None:
            while sub.try_recv() is not None:
                pass
            return
    raise TimeoutError(f"no route to a subscriber of {key}")


@pytest.mark.parametrize("identity,name,allowed", [
    ("planner", "cmd", True), ("plant", "joint_states", True), ("estimator", "robot_state", True),
    ("operator", "reference", True), ("logger", "diagnostics", True),
    ("estimator", "cmd", False), ("plant", "cmd", False), ("logger", "cmd", False), ("operator", "cmd", False),
    ("stranger", "cmd", False), ("planner", "joint_states", False), ("estimator", "joint_states", False),
    ("planner", "robot_state", False),
])
def test_an_identity_publishes_only_its_own_topics(sessions, identity, name, allowed):
    key = topics.key(name, ROBOT)
    publisher = security.publishers(topics.TOPICS[name])[0]
    listener = sessions("logger")
    sub = listener.declare_subscriber(key, zenoh.handlers.FifoChannel(10_000))
    good = sessions(publisher) if publisher != identity else None
    tested = sessions(identity, certs_dir=sessions.pki) if identity == "stranger" else sessions(identity)
    _wait_routed(good or tested, sub, key)
    for n in range(20):
        tested.put(key, f"from {identity} {n}".encode())
    marker = f"marker from {publisher}".encode()
    (good or tested).put(key, marker)
    got = _drain_until(sub, marker)
    from_tested = [g for g in got if g.startswith(f"from {identity}".encode())]
    assert len(from_tested) == (20 if allowed else 0), got[:5]


def test_a_stranger_sees_nothing(sessions):
    key = topics.key("cmd", ROBOT)
    stranger_sub = sessions("stranger", certs_dir=sessions.pki).declare_subscriber(key, zenoh.handlers.FifoChannel(100))
    sub = sessions("logger").declare_subscriber(key, zenoh.handlers.FifoChannel(1000))
    planner = sessions("planner")
    _wait_routed(planner, sub, key)
    planner.put(key, b"marker")
    _drain_until(sub, b"marker")
    assert stranger_sub.try_recv() is None


def test_liveliness_tokens_only_in_ones_own_name(sessions):
    estimator = sessions("estimator")
    tokens = [estimator.liveliness().declare_token(topics.node_token_key(name, ROBOT))
              for name in ("planner", "estimator", "estimator_2")]
    watcher = sessions("operator")
    deadline = time.monotonic() + 10
    seen: set[str] = set()
    while not {"estimator", "estimator_2"} <= seen and time.monotonic() < deadline:
        replies = watcher.liveliness().get(topics.node_token_key("*", ROBOT), timeout=1.0)
        seen = {str(r.ok.key_expr).rsplit("/", 1)[1] for r in replies if r.ok is not None}
    assert seen == {"estimator", "estimator_2"}
    for token in tokens:
        token.undeclare()


def test_latched_topic_answered_by_its_publisher_only(sessions):
    key = topics.key("robot_description", ROBOT)
    impostor = sessions("planner").declare_queryable(key, zenoh.handlers.FifoChannel(8))
    plant = sessions("plant").declare_queryable(key, zenoh.handlers.FifoChannel(8))
    asker = sessions("logger")
    time.sleep(0.3)  # let the declarations reach the router
    replies = asker.get(key, zenoh.handlers.FifoChannel(8), timeout=3.0)
    deadline = time.monotonic() + 3.0
    answered = False
    while time.monotonic() < deadline and not answered:
        if (query := plant.try_recv()) is not None:
            query.reply(key, b"urdf")
            query.drop()
            answered = True
        time.sleep(0.01)
    assert answered and impostor.try_recv() is None
    assert [r.ok.payload.to_bytes() for r in replies if r.ok is not None] == [b"urdf"]


@pytest.mark.parametrize("who", ["no certificate", "foreign CA", "self-signed", "plain tcp", "wrong root CA"])
def test_a_peer_without_a_valid_certificate_cannot_connect(pki, tls_router, who):
    endpoint = tls_router.endpoint
    if who == "no certificate":
        conf = _read_conf(pki / "planner.json5")
        tls = conf["transport"]["link"]["tls"]
        for k in ("listen_certificate", "listen_private_key", "connect_certificate", "connect_private_key"):
            del tls[k]
        conf["connect"]["endpoints"] = [endpoint]
        config = zenoh.Config.from_json5(json.dumps(conf))
    elif who == "foreign CA":  # signed by another CA, but trusting ours, and named planner
        config = _client_conf(pki, "planner", endpoint, certs_dir=pki / "foreign")
    elif who == "self-signed":
        own = pki / "selfsigned"
        own.mkdir(exist_ok=True)
        certs_cli._openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                           "-keyout", "planner.key", "-out", "planner.pem", "-days", "2", "-subj", "/CN=planner",
                           "-addext", "subjectAltName=DNS:planner", cwd=own)
        config = _client_conf(pki, "planner", endpoint, certs_dir=own)
    elif who == "wrong root CA":  # our own valid certificate, but not trusting the router's CA
        config = _client_conf(pki, "planner", endpoint, root_ca=pki / "foreign" / "ca.pem")
    else:
        config = zenoh.Config()
        for k, v in [("mode", "client"), ("scouting/multicast/enabled", False),
                     ("connect/endpoints", [endpoint.replace("tls/", "tcp/")])]:
            config.insert_json5(k, json.dumps(v))
    with pytest.raises(Exception, match="Unable to connect"):
        zenoh.open(config).close()


def test_a_secured_launch_file_runs_its_graph_over_mtls(pki, tmp_path):
    """``security:`` in a launch file: the launcher's router, its own session and the node all
    use the certificates of ``certs_dir`` (identities router, operator, plant) and TLS only."""
    import yaml

    port = free_port()
    launch = tmp_path / "secured.yaml"
    launch.write_text(yaml.safe_dump({
        "robot": "sec1", "timing": "realtime", "scenario": 1, "duration_s": 4,
        "security": {"certs_dir": str(pki)}, "router": {"endpoint": f"tls/127.0.0.1:{port}"},
        "nodes": {"plant": {}}}))
    done = subprocess.run(mmpc_command("launch", str(launch)), capture_output=True, text=True, timeout=150)
    out = done.stdout + done.stderr
    assert done.returncode == 0, out[-3000:]
    assert "plant is up" in out, out[-3000:]  # its liveliness token reached the launcher through the ACL
    router_conf = json.loads((pki / "zenoh-sec1-router.json5").read_text().split("\n", 1)[1])
    assert router_conf["transport"]["link"]["protocols"] == ["tls"]
    assert "mmpc/sec1/cmd" in json.dumps(router_conf["access_control"])
    # the same file without the certificates refuses to start (one-line error, exit 2)
    launch.write_text(launch.read_text().replace(str(pki), str(tmp_path / "nowhere")))
    done = subprocess.run(mmpc_command("launch", str(launch)), capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "mmpc certs" in done.stderr, done.stdout + done.stderr
