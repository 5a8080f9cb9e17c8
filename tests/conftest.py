"""Shared fixtures: a zenoh router, real node processes and a test session beside them.

    def test_plant_moves(start_node, test_session):
        plant = start_node("plant", params={"dt_s": 0.004}, timing="lockstep")
        test_session.subscribe("joint_states")
        test_session.publish("cmd", msg)
        rx = test_session.wait_for("joint_states", timeout=5.0)

- ``zenoh_router``: ``mmpc router`` on a free 127.0.0.1 port, one per test module; its
  ``.endpoint`` is e.g. ``tcp/127.0.0.1:40123``.
- ``robot_name``: a robot name unique to the test, so tests sharing a router never see
  each other's traffic.
- ``test_session``: a :class:`mmpc.runtime.testing.TestSession` on that robot.
- ``start_node(kind, params=..., name=..., timing=..., scenario=..., wait=True)``: starts
  ``mmpc node KIND`` as a process and waits for its liveliness token. At teardown every
  node still running gets SIGTERM and must exit 0 (set ``node.expect_exit = None`` to skip
  the check); the output of every node is printed when a test fails.
"""
from __future__ import annotations

import uuid

import pytest


@pytest.hookimpl(tryfirst=True, hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)


@pytest.fixture(scope="module")
def zenoh_router(tmp_path_factory):
    from mmpc.runtime.testing import RouterProcess

    router = RouterProcess.start(log_path=tmp_path_factory.mktemp("router") / "router.log")
    yield router
    router.stop()


@pytest.fixture
def robot_name():
    return "t" + uuid.uuid4().hex[:8]


@pytest.fixture
def test_session(zenoh_router, robot_name):
    from mmpc.runtime.testing import TestSession

    with TestSession(zenoh_router.endpoint, robot_name) as session:
        yield session


@pytest.fixture
def start_node(request, zenoh_router, robot_name, test_session, tmp_path):
    from mmpc.runtime.testing import start_node_process

    started = []

    def start(kind: str, *, params: dict | None = None, name: str | None = None, wait: bool = True,
              timing: str = "realtime", ready_timeout_s: float = 60.0, **kwargs):
        instance = name or kind
        node = start_node_process(kind, endpoint=zenoh_router.endpoint, robot=robot_name, name=instance,
                                  params=params, timing=timing, log_path=tmp_path / f"{instance}.log", **kwargs)
        node.expect_exit = 0
        started.append(node)
        if wait:
            node.wait_ready(test_session, ready_timeout_s)
        return node

    yield start
    failures = []
    for node in started:
        code = node.stop()
        if node.expect_exit is not None and code != node.expect_exit:
            failures.append(f"node {node.instance} exited with {code} (expected {node.expect_exit})")
    failed = getattr(request.node, "rep_call", None) is not None and request.node.rep_call.failed
    if failed or failures:
        for node in started:
            print(f"----- output of node {node.instance} ({node.kind}) -----\n{node.output()}")
    assert not failures, "; ".join(failures)
