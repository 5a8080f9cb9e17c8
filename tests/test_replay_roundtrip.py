"""``mmpc replay``: pacing, filters, and a replay into a logger gives the recorded samples back
byte for byte, in the same order."""
from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

from mmpc.logger import samples as smp
from mmpc.logger.recorder import McapRecorder
from mmpc.msgs import codec, topics
from mmpc.msgs.samples import random_message
from mmpc.runtime.testing import mmpc_command
from mmpc.tools.replay import Pacer, remap_key, topic_filter

from test_logger_node import wait_recorded


class FakeTime:
    def __init__(self):
        self.t = 10.0
        self.sleeps = []

    def clock(self):
        return self.t

    def sleep(self, dt):
        self.sleeps.append(dt)
        self.t += dt


@pytest.mark.parametrize("rate", [1.0, 2.0, 0.5])
def test_pacer_follows_log_times_scaled_by_rate(rate):
    ft = FakeTime()
    pacer = Pacer(rate, clock=ft.clock, sleep=ft.sleep)
    log_ns = [5_000_000_000, 5_100_000_000, 5_100_000_000, 6_000_000_000, 8_500_000_000]
    released = []
    for t in log_ns:
        pacer.wait(t)
        released.append(ft.t - 10.0)
    expected = [(t - log_ns[0]) * 1e-9 / rate for t in log_ns]
    assert released == pytest.approx(expected, abs=1e-9)


def test_pacer_at_max_never_sleeps():
    ft = FakeTime()
    pacer = Pacer(None, clock=ft.clock, sleep=ft.sleep)
    for t in (0, 10**9, 10**12):
        pacer.wait(t)
    assert ft.sleeps == []


def test_topic_names_and_robot_remap():
    assert topic_filter(["cmd", "/tf", "mmpc/mm0/clock", " ground_truth/ee_pose "]) == {
        "/cmd", "/tf", "mmpc/mm0/clock", "/ground_truth/ee_pose"}
    assert topic_filter(None) is None
    assert remap_key("mmpc/mm0/ground_truth/ee_pose", "r2") == "mmpc/r2/ground_truth/ee_pose"
    assert remap_key("other/key", "r2") == "other/key"
    assert remap_key("mmpc/mm0/cmd", None) == "mmpc/mm0/cmd"


def _synthetic_log(path, robot, rng, n_rounds=4):
    """A log written by the recorder core: every table topic, several publishers, in rounds."""
    rows = list(topics.TOPICS.values())
    gids = {t.name: bytes(rng.integers(0, 256, 16, dtype=np.uint8)) for t in rows}
    expected = []
    with McapRecorder(path) as rec:
        t_ns = 1_000_000_000
        for k in range(n_rounds):
            for t in rows:
                payload = codec.encode(random_message(t.type, rng))
                att = codec.Attachment(k + 1, t_ns, gids[t.name]).to_bytes()
                key = topics.key(t.name, robot)
                rec.record(key, codec.encoding_for(t.type), att, payload, t_ns)
                expected.append((key, codec.encoding_for(t.type), att, payload))
                t_ns += 1_000_000
    return expected, {g.hex() for g in gids.values()}


def _run_replay(endpoint, path, *args):
    out = subprocess.run(mmpc_command("replay", str(path), "--connect", endpoint, "--delay-s", "0.3", *args),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_replay_into_a_logger_is_byte_identical_and_in_order(start_node, test_session, zenoh_router, tmp_path):
    rng = np.random.default_rng(12)
    src, dst = tmp_path / "src.mcap", tmp_path / "dst.mcap"
    expected, gids = _synthetic_log(src, test_session.robot, rng)
    test_session.subscribe("diagnostics")
    logger = start_node("logger", params={"out": str(dst)})
    stdout = _run_replay(zenoh_router.endpoint, src, "--max")
    assert f"replayed {len(expected)} samples" in stdout
    wait_recorded(test_session, len(expected))
    assert logger.stop() == 0
    got = [(s.key, s.encoding, s.attachment, s.payload) for s in smp.read_samples(dst)
           if s.attachment is not None and codec.Attachment.from_bytes(s.attachment).gid.hex() in gids]
    # per publisher: the exact recorded samples, in the recorded order
    for gid in gids:
        mine = lambda rows: [r for r in rows if codec.Attachment.from_bytes(r[2]).gid.hex() == gid]  # noqa: E731
        assert mine(got) == mine(expected)
    # across publishers: the recorded order too, among topics of one priority (zenoh queues
    # priorities separately, so samples of different priorities sent at once may overtake)
    for prio in {t.priority for t in topics.TOPICS.values()}:
        names = {topics.key(t.name, test_session.robot) for t in topics.TOPICS.values() if t.priority == prio}
        assert [r for r in got if r[0] in names] == [r for r in expected if r[0] in names], prio
    assert len(got) == len(expected)


def test_replay_keep_order_gives_the_recorded_global_order(start_node, test_session, zenoh_router, tmp_path):
    rng = np.random.default_rng(14)
    src, dst = tmp_path / "src.mcap", tmp_path / "dst.mcap"
    expected, gids = _synthetic_log(src, test_session.robot, rng)
    test_session.subscribe("diagnostics")
    logger = start_node("logger", params={"out": str(dst)})
    _run_replay(zenoh_router.endpoint, src, "--max", "--keep-order")
    wait_recorded(test_session, len(expected))
    assert logger.stop() == 0
    got = [(s.key, s.encoding, s.attachment, s.payload) for s in smp.read_samples(dst)
           if s.attachment is not None and codec.Attachment.from_bytes(s.attachment).gid.hex() in gids]
    assert got == expected


def test_replay_topic_filter_and_robot_remap(start_node, test_session, zenoh_router, tmp_path):
    rng = np.random.default_rng(13)
    src, dst = tmp_path / "src.mcap", tmp_path / "dst.mcap"
    expected, _ = _synthetic_log(src, "recorded", rng, n_rounds=3)
    test_session.subscribe("diagnostics")
    logger = start_node("logger", params={"out": str(dst)})
    _run_replay(zenoh_router.endpoint, src, "--rate", "20", "--topics", "robot_state", "/reference", "clock",
                "--robot", test_session.robot)
    wanted = {"robot_state", "reference", "clock"}
    want = [(remap_key(k, test_session.robot), e, a, p) for k, e, a, p in expected if topics.split_key(k)[1] in wanted]
    wait_recorded(test_session, len(want))
    assert logger.stop() == 0
    got = [(s.key, s.encoding, s.attachment, s.payload) for s in smp.read_samples(dst)
           if topics.split_key(s.key)[1] in wanted]
    assert sorted(got, key=lambda r: r[2]) == sorted(want, key=lambda r: r[2])
    # the paced replay spans the recorded time / 20 (3 rounds x 19 topics x 1 ms = 57 ms -> ~3 ms)
    # (not asserted: speed is for benchmarks)


def test_replay_loops_and_delivers_exact_samples_in_process(tmp_path):
    """``replay()`` on an isolated session, with a subscriber in the same session."""
    import zenoh

    from mmpc.runtime.session import ZenohParams, open_session
    from mmpc.tools.replay import replay

    rng = np.random.default_rng(15)
    src = tmp_path / "src.mcap"
    expected, _ = _synthetic_log(src, "loop", rng, n_rounds=2)
    session = open_session(ZenohParams(mode="peer", connect=[], listen=[]))
    try:
        sub = session.declare_subscriber("mmpc/loop/**", zenoh.handlers.FifoChannel(10_000))
        passes = []
        stats = replay(session, src, rate=None, loop=True, keep_order=True,
                       should_stop=lambda: len(passes) >= 3 * len(expected),
                       on_sample=lambda s: passes.append(s))
        got = []
        while (x := sub.try_recv()) is not None:
            got.append((str(x.key_expr), str(x.encoding), x.attachment.to_bytes(), x.payload.to_bytes()))
    finally:
        session.close()
    assert stats.published == 3 * len(expected) and stats.loops >= 3
    assert got == expected * 3  # each pass identical to the recording (attachments included)


def test_a_ros2_wire_log_replays_on_the_ros2_wire(test_session, zenoh_router, tmp_path):
    """Recorded from rmw_zenoh-style keys (no encoding), replayed on the same keys, byte for byte."""
    import zenoh

    from mmpc.msgs.layout import Layout

    rng = np.random.default_rng(15)
    layout = Layout("ros2", test_session.robot, 3)
    src = tmp_path / "ros2.mcap"
    expected = []
    with McapRecorder(src) as rec:
        t_ns = 1_000_000_000
        for k in range(3):
            for t in topics.TOPICS.values():
                payload = codec.encode(random_message(t.type, rng))
                att = codec.Attachment(k + 1, t_ns, t.name.encode().ljust(16, b"_")[:16]).to_bytes()
                rec.record(layout.key(t), "zenoh/bytes", att, payload, t_ns)
                expected.append((layout.key(t), "zenoh/bytes", att, payload))
                t_ns += 1_000_000
        assert rec.stray == {}
    sub = test_session.session.declare_subscriber(layout.prefix(), zenoh.handlers.FifoChannel(10_000))
    try:
        _run_replay(zenoh_router.endpoint, src, "--max")
        got, deadline = [], time.monotonic() + 20
        while len(got) < len(expected) and time.monotonic() < deadline:
            s = sub.try_recv()
            if s is None:
                time.sleep(0.01)
                continue
            got.append((str(s.key_expr), str(s.encoding), s.attachment.to_bytes(), s.payload.to_bytes()))
    finally:
        sub.undeclare()
    for key in {e[0] for e in expected}:  # per publisher (one a key here): exactly the recording
        assert [g for g in got if g[0] == key] == [e for e in expected if e[0] == key], key
    assert len(got) == len(expected)
