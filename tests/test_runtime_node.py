"""Node processes over a real zenoh router: delivery, loss detection, bad input, signals, liveliness."""
import signal
import struct
import time

import numpy as np
import pytest

from mmpc.msgs import codec
from mmpc.runtime.testing import diagnostics_values


def _parse_event(text: str) -> dict:
    return {k: int(v) for k, v in (item.split("=") for item in text.split()[1:])}


def _ping(index: int, stamp_ns: int | None = None):
    return codec.new("mmpc_msgs/msg/Command", header=codec.header(stamp_ns if stamp_ns is not None else time.time_ns()),
                     joint_velocities=[float(index)] + [0.0] * 6)


@pytest.mark.slow
def test_ten_thousand_messages_in_order_without_loss(start_node, test_session):
    test_session.subscribe("events")
    start_node("echo", params={"expect": 10_000, "answer": False, "overflow": "block", "depth": 1000})
    start_node("talker", params={"count": 10_000, "rate_hz": 500, "burst": 40})
    rx = test_session.wait_for_event("echo_done", timeout=60)
    got = _parse_event(rx.msg.data)
    assert got == {"received": 10_000, "lost": 0, "out_of_order": 0, "last_index": 9_999}


def test_sequence_gaps_are_reported_as_loss(start_node, test_session):
    test_session.subscribe("events")
    test_session.subscribe("diagnostics")
    skip = [10, 500, 501, 502, 1998]
    start_node("echo", params={"expect": 2000, "answer": False})
    start_node("talker", params={"count": 2000, "rate_hz": 500, "burst": 10, "skip": skip})
    got = _parse_event(test_session.wait_for_event("echo_done", timeout=30).msg.data)
    assert got == {"received": 2000 - len(skip), "lost": len(skip), "out_of_order": 0, "last_index": 1999}
    status = test_session.wait_for_diagnostics(
        lambda st: st.name == "echo: inputs" and diagnostics_values(st).get("bench/ping/lost") == str(len(skip)))
    assert diagnostics_values(status)["bench/ping/accepted"] == str(2000 - len(skip))


def test_bad_samples_are_counted_reported_and_dropped(start_node, test_session):
    test_session.subscribe("bench/pong")
    test_session.subscribe("diagnostics")
    start_node("echo")
    t0 = time.time_ns()
    test_session.publish("bench/ping", _ping(0, t0))
    assert int(test_session.wait_for("bench/pong").msg.joint_velocities[0]) == 0

    test_session.publish_raw("bench/ping", b"\x00\x01\x00\x00 certainly not a Command")  # undecodable
    string = codec.encode(codec.new("std_msgs/msg/String", data="hello"))
    test_session.publish_raw("bench/ping", string, encoding=codec.encoding_for("std_msgs/msg/String"))  # wrong type
    test_session.publish_raw("bench/ping", codec.encode(_ping(1)), attachment=None)  # no attachment
    nan = _ping(2, t0 + 2)
    nan.base_twist[1] = np.nan
    test_session.publish("bench/ping", nan)  # non-finite
    test_session.publish("bench/ping", _ping(3, t0 - 1))  # stamp older than the first one: backwards

    def all_counted(st):
        v = diagnostics_values(st)
        return st.name == "echo: inputs" and all(v.get(f"bench/ping/{r}") == "1" for r in
                                                 ("undecodable", "wrong_type", "bad_attachment", "non_finite", "stamp_backwards"))

    status = test_session.wait_for_diagnostics(all_counted, timeout=5)
    assert status.level in (status.OK, status.WARN) and "bench/ping" in status.message

    # still alive and answering, and no bad sample was answered
    test_session.publish("bench/ping", _ping(4, t0 + 4))
    rx = test_session.wait_for("bench/pong")
    assert int(rx.msg.joint_velocities[0]) == 4


def test_a_problem_is_reported_at_once_with_level_warn(start_node, test_session):
    test_session.subscribe("diagnostics")
    # the regular report comes every 60 s here: a report within the wait below is the immediate one
    start_node("echo", extra_args=["--diagnostics-period-s", "60"])
    first = test_session.wait_for_diagnostics(lambda st: st.name == "echo: inputs")  # the one at start
    assert first.level == first.OK
    test_session.publish_raw("bench/ping", b"garbage")
    warn = test_session.wait_for_diagnostics(lambda st: st.name == "echo: inputs", timeout=20)
    assert warn.level == warn.WARN
    assert "undecodable" in warn.message and "bench/ping" in warn.message


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_ends_a_node_within_one_second_with_code_zero(start_node, test_session, sig):
    node = start_node("talker", params={"rate_hz": 200})
    test_session.wait_for("bench/ping", timeout=10)
    code = node.stop(sig, timeout_s=10)
    assert code == 0
    assert node.stop_duration_s < 1.0, f"exit took {node.stop_duration_s:.3f} s"


def test_liveliness_token_follows_the_node(start_node, test_session):
    node = start_node("echo")
    assert test_session.node_alive("echo")
    assert node.stop() == 0
    deadline = time.monotonic() + 5
    while test_session.node_alive("echo") and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not test_session.node_alive("echo")


def test_attachment_on_the_wire_is_rmw_zenoh_layout(start_node, test_session):
    test_session.subscribe("bench/ping")
    start_node("talker", params={"rate_hz": 100})
    a = test_session.wait_for("bench/ping")
    b = test_session.wait_for("bench/ping")
    assert b.sequence_number == a.sequence_number + 1 and a.gid == b.gid and len(a.gid) == 16
    assert abs(a.source_timestamp_ns - time.time_ns()) < 5e9
    raw = codec.Attachment(a.sequence_number, a.source_timestamp_ns, a.gid).to_bytes()
    assert struct.unpack("<qqB", raw[:17]) == (a.sequence_number, a.source_timestamp_ns, 16)
