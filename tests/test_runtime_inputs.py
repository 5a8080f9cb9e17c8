"""The pure checks of received samples, loss tracking, timers and clocks (no network)."""
import numpy as np
import pytest

from mmpc.msgs import codec
from mmpc.runtime.clock import ManualClock, SimClock
from mmpc.runtime.diagnostics import OK, WARN, inputs_status
from mmpc.runtime.inputs import LossTracker, Received, Rejection, TopicChecker
from mmpc.runtime.node import Timer

CMD = "mmpc_msgs/msg/Command"
GID_A, GID_B = b"A" * 16, b"B" * 16


def _sample(seq, stamp_ns=None, gid=GID_A, msg=None):
    msg = msg or codec.new(CMD, header=codec.header(stamp_ns if stamp_ns is not None else seq * 1000))
    return codec.encode(msg), codec.encoding_for(CMD), codec.Attachment(seq, 123, gid).to_bytes()


def test_a_good_sample_is_accepted_with_its_metadata():
    c = TopicChecker("cmd", CMD)
    rx = c.check(*_sample(1, 5000), "mmpc/mm0/cmd")
    assert isinstance(rx, Received)
    assert (rx.sequence_number, rx.source_timestamp_ns, rx.gid, rx.stamp_ns, rx.key) == (1, 123, GID_A, 5000, "mmpc/mm0/cmd")
    assert c.counts() == {"accepted": 1, "lost": 0} and c.problems == 0


def test_each_reason():
    c = TopicChecker("cmd", CMD)
    payload, enc, att = _sample(1)
    nan = codec.new(CMD)
    nan.base_twist[2] = np.inf
    cases = [
        (dict(payload=payload, encoding=enc, attachment=att, is_put=False), "not_put"),
        (dict(payload=payload, encoding="application/cdr;std_msgs/msg/String", attachment=att), "wrong_type"),
        (dict(payload=payload, encoding="zenoh/bytes", attachment=att), "wrong_type"),
        (dict(payload=payload, encoding=enc, attachment=None), "bad_attachment"),
        (dict(payload=payload, encoding=enc, attachment=att[:-1]), "bad_attachment"),
        (dict(payload=b"junk", encoding=enc, attachment=codec.Attachment(2, 0, GID_A).to_bytes()), "undecodable"),
        (dict(payload=codec.encode(nan), encoding=enc, attachment=codec.Attachment(3, 0, GID_A).to_bytes()), "non_finite"),
    ]
    for kwargs, reason in cases:
        result = c.check(key="k", **kwargs)
        assert isinstance(result, Rejection) and result.reason == reason, (reason, result)
    assert "base_twist[2]=inf" in c.last_problem
    assert c.dropped["wrong_type"] == 2 and c.dropped["bad_attachment"] == 2 and c.accepted == 0


def test_stamps_backwards_per_publisher():
    c = TopicChecker("cmd", CMD)
    assert isinstance(c.check(*_sample(1, 100), "k"), Received)
    assert isinstance(c.check(*_sample(1, 50, gid=GID_B), "k"), Received)  # another publisher: its own history
    assert isinstance(c.check(*_sample(2, 100), "k"), Received)  # equal is fine
    r = c.check(*_sample(3, 99), "k")
    assert isinstance(r, Rejection) and r.reason == "stamp_backwards"
    assert isinstance(c.check(*_sample(4, 101), "k"), Received)
    unchecked = TopicChecker("cmd", CMD, check_stamps=False)
    assert isinstance(unchecked.check(*_sample(1, 5), "k"), Received)
    assert isinstance(unchecked.check(*_sample(2, 4), "k"), Received)


def test_stamp_of_types_without_header_is_the_attachment_time():
    c = TopicChecker("events", "std_msgs/msg/String")
    msg = codec.new("std_msgs/msg/String", data="converged")
    ok = c.check(codec.encode(msg), codec.encoding_for("std_msgs/msg/String"), codec.Attachment(1, 777, GID_A).to_bytes(), "k")
    assert ok.stamp_ns == 777
    late = c.check(codec.encode(msg), codec.encoding_for("std_msgs/msg/String"), codec.Attachment(2, 776, GID_A).to_bytes(), "k")
    assert late.reason == "stamp_backwards"


def test_loss_and_duplicates():
    t = LossTracker()
    assert t.observe("k", GID_A, 5) == ("ok", 0)  # the first sample seen starts the count
    assert t.observe("k", GID_A, 6) == ("ok", 0)
    assert t.observe("k", GID_A, 9) == ("gap", 2)
    assert t.observe("k", GID_A, 9) == ("duplicate", 0)
    assert t.observe("k", GID_A, 3) == ("duplicate", 0)
    assert t.observe("k", GID_B, 1) == ("ok", 0)
    assert t.observe("other", GID_A, 1) == ("ok", 0)
    assert t.lost == 2 and t.publishers == 3


def test_gap_counts_as_a_problem_and_duplicates_do_not():
    c = TopicChecker("cmd", CMD)
    c.check(*_sample(1), "k")
    c.check(*_sample(4), "k")
    assert c.loss.lost == 2 and c.problems == 1 and "2 sample(s) lost" in c.last_problem
    assert c.check(*_sample(4), "k").reason == "duplicate"
    assert c.problems == 1


def test_inputs_status():
    c = TopicChecker("cmd", CMD)
    c.check(*_sample(1), "k")
    assert inputs_status([c], new_problems=False).level == OK
    c.check(b"x", codec.encoding_for(CMD), codec.Attachment(2, 0, GID_A).to_bytes(), "k")
    st = inputs_status([c], new_problems=True)
    assert st.level == WARN and st.values == {"cmd/accepted": 1, "cmd/lost": 0, "cmd/undecodable": 1}
    assert st.message.startswith("dropped a sample on 'cmd': undecodable")
    assert inputs_status([c], new_problems=False).level == OK


def test_timer_fires_on_period_and_skips_missed_ticks():
    clock = ManualClock(0)
    t = Timer(0.1, lambda now: None, clock)
    fired = []
    for now_ms in [0, 50, 99, 100, 150, 200, 201, 550, 600]:
        if t.due(now_ms * 1_000_000):
            fired.append(now_ms)
    assert fired == [100, 200, 550, 600] and t.skipped == 2


def test_timer_waits_for_a_sim_clock():
    clock = SimClock()
    t = Timer(0.5, lambda now: None, clock)
    assert clock.now_ns() is None and not t.due(clock.now_ns())
    clock.observe(10_000_000_000)
    clock.observe(9_000_000_000)  # an older clock sample does not move time back
    assert clock.now_ns() == 10_000_000_000
    assert not t.due(clock.now_ns())
    clock.observe(10_500_000_000)
    assert t.due(clock.now_ns())


def test_a_stamp_ahead_of_the_clock_is_refused_and_not_remembered():
    now = [10_000]
    c = TopicChecker("cmd", CMD, max_future_s=1e-6, now_ns=lambda: now[0])   # 1000 ns ahead at most
    assert isinstance(c.check(*_sample(1, 10_000), "k"), Received)
    r = c.check(*_sample(2, 10**15), "k")                      # far ahead: refused
    assert isinstance(r, Rejection) and r.reason == "stamp_future" and "ahead of this node's clock" in r.detail
    assert isinstance(c.check(*_sample(3, 11_000), "k"), Received)    # the limit itself passes
    assert isinstance(c.check(*_sample(4, 11_000), "k"), Received)    # and the refused one was not remembered
    assert c.check(*_sample(5, 12_001), "k").reason == "stamp_future"
    now[0] = 20_000                                            # the clock moves on: a stamp due now passes
    assert isinstance(c.check(*_sample(6, 12_001), "k"), Received)
    assert c.counts() == {"accepted": 4, "lost": 0, "stamp_future": 2}
    # without the check (the default) that one sample poisons the publisher's stamp memory
    plain = TopicChecker("cmd", CMD)
    assert isinstance(plain.check(*_sample(1, 10**15), "k"), Received)
    assert plain.check(*_sample(2, 11_000), "k").reason == "stamp_backwards"


def test_the_future_check_waits_for_a_clock_and_spares_stamps_without_a_header():
    now = [None]
    c = TopicChecker("cmd", CMD, max_future_s=0.5, now_ns=lambda: now[0])
    assert isinstance(c.check(*_sample(1, 10**15), "k"), Received)   # lockstep before the first clock
    s = TopicChecker("events", "std_msgs/msg/String", max_future_s=0.0, now_ns=lambda: 0)
    msg = codec.new("std_msgs/msg/String", data="converged")          # the attachment's wall time: another clock
    ok = s.check(codec.encode(msg), codec.encoding_for("std_msgs/msg/String"),
                 codec.Attachment(1, 10**18, GID_A).to_bytes(), "k")
    assert isinstance(ok, Received)
    unordered = TopicChecker("cmd", CMD, check_stamps=False, max_future_s=0.5, now_ns=lambda: 0)
    assert unordered.check(*_sample(1, 10**15), "k").reason == "stamp_future"   # independent of the order check
    with pytest.raises(ValueError):
        TopicChecker("cmd", CMD, max_future_s=0.5)
