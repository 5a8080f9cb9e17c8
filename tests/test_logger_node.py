"""The logger as a process: what it records reads back identically with two independent readers;
loss is counted; SIGTERM finishes the file; after SIGKILL ``mmpc recover`` repairs it."""
from __future__ import annotations

import signal
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from mmpc.logger import samples as smp
from mmpc.logger.recover import recover
from mmpc.msgs import codec, topics
from mmpc.msgs.samples import random_message
from mmpc.runtime.testing import diagnostics_values

from test_logger_recorder import plain

N_PER_TOPIC = 5


def wait_recorded(session, n_min, timeout=20.0, instance="logger"):
    """The logger's diagnostics values once it has recorded at least ``n_min`` messages."""
    found = session.wait_for_diagnostics(
        lambda st: st.name == f"{instance}: recording" and int(diagnostics_values(st)["messages"]) >= n_min, timeout)
    return diagnostics_values(found)


def file_metadata(path):
    with open(path, "rb") as f:
        out = {}
        for m in make_reader(f).iter_metadata():
            out.setdefault(m.name, []).append(dict(m.metadata))
    return out


def test_every_type_reads_back_identically(start_node, test_session, tmp_path):
    path = tmp_path / "all.mcap"
    test_session.subscribe("diagnostics")
    logger = start_node("logger", params={"out": str(path)}, seed=11)
    rng = np.random.default_rng(4)
    sent = []  # (topic, payload, plain message) in publication order, one publisher each
    for _ in range(N_PER_TOPIC):
        for t in topics.TOPICS.values():
            msg = random_message(t.type, rng)
            test_session.publish(t.name, msg)
            sent.append((t.ros_name, codec.encode(msg), plain(msg)))
    wait_recorded(test_session, len(sent))
    assert logger.stop() == 0
    gids = {out.gid.hex() for out in test_session._outboxes.values()}
    ours = _streams_of(path, gids)  # the logger also records its own events and diagnostics

    with AnyReader([path]) as reader:  # rosbags gives no sequence: keep the samples we sent
        sent_payloads = {(t, p) for t, p, _ in sent}
        got_rb = [(c.topic, bytes(raw), plain(reader.deserialize(raw, c.msgtype))) for c, _, raw in reader.messages()
                  if (c.topic, bytes(raw)) in sent_payloads]
    with open(path, "rb") as f:
        got_mc = [(ch.topic, bytes(m.data), plain(dec)) for _, ch, m, dec in
                  make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
                  if (ch.topic, m.sequence >> smp.SEQUENCE_LOW_BITS) in ours]
    # one publisher a topic: each topic's samples arrive in publication order
    for got in (got_rb, got_mc):
        assert sorted(got, key=lambda x: x[0]) == sorted(sent, key=lambda x: x[0])
        for name in {t for t, _, _ in sent}:
            assert [g for g in got if g[0] == name] == [s for s in sent if s[0] == name]
    meta = file_metadata(path)
    assert meta["mmpc.run"][0]["seed"] == "11" and meta["mmpc.run"][0]["robot"] == test_session.robot
    # the URDF metadata comes from the robot_description sample (no urdf parameter given)
    urdf_sample = next(s for s in sent if s[0] == "/robot_description")
    assert meta["mmpc.urdf"][0]["text"] == urdf_sample[2]["data"]


def _streams_of(path, gids):
    """(topic, stream index) of every stream of the file from one of these publishers."""
    return {(m["topic"], int(m["index"])) for m in file_metadata(path).get(smp.META_STREAM, [])
            if m[smp.META_GID] in gids}


def test_sequence_gaps_are_counted_on_diagnostics_and_in_the_file(start_node, test_session, tmp_path):
    path = tmp_path / "gaps.mcap"
    test_session.subscribe("diagnostics")
    logger = start_node("logger", params={"out": str(path)})
    out = test_session.outbox("cmd")
    payload = codec.encode(codec.new("mmpc_msgs/msg/Command"))
    seqs = [1, 2, 3, 7, 8, 20, 21]  # lost: 4-6 and 9-19 = 3 + 11
    for s in seqs:
        out.put_payload(payload, sequence_number=s)
    values = wait_recorded(test_session, len(seqs))
    deadline = time.monotonic() + 10
    while int(values["lost"]) < 14 and time.monotonic() < deadline:
        values = wait_recorded(test_session, len(seqs))
    assert values["lost"] == "14"
    assert values[f"/cmd {out.gid.hex()[:8]}"] == "received=7 lost=14 out_of_order=0"
    assert logger.stop() == 0
    final = [m for m in file_metadata(path)["mmpc.loss"] if m["final"] == "true"]
    assert len(final) == 1 and final[0]["lost"] == "14"


def test_sigterm_finishes_the_file(start_node, test_session, tmp_path):
    out_dir = tmp_path / "runs"
    test_session.subscribe("diagnostics")
    logger = start_node("logger", params={"out": str(out_dir)})
    for i in range(300):
        test_session.publish("cmd", codec.new("mmpc_msgs/msg/Command", joint_velocities=[float(i)] + [0.0] * 6))
    wait_recorded(test_session, 300)
    assert logger.stop(signal.SIGTERM) == 0
    (path,) = out_dir.glob("run_*.mcap")
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()  # footer, summary and chunk index are there
        assert summary is not None and summary.statistics.message_count >= 300
        cmds = [m for _, ch, m in reader.iter_messages(topics=["/cmd"])]
    assert [codec.decode(m.data, "mmpc_msgs/msg/Command").joint_velocities[0] for m in cmds] == list(range(300))
    assert recover(path, tmp_path / "again.mcap").complete


def test_a_message_in_flight_at_the_signal_is_still_recorded(start_node, test_session, tmp_path):
    """The launcher stops the graph on a ``stop_on_event`` event that it and the logger receive at the
    same time: the event that ended the run (``gave_up``) must still reach the run's log (it missed
    scenario 1's, whose table then read ``stuck``, not ``unreachable``)."""
    path = tmp_path / "linger.mcap"
    test_session.subscribe("diagnostics")
    logger = start_node("logger", params={"out": str(path)})
    test_session.publish("events", codec.new("std_msgs/msg/String", data="before"))
    wait_recorded(test_session, 1)
    logger.popen.send_signal(signal.SIGINT)
    time.sleep(0.1)  # in flight: published after the signal, well within the logger's 0.3 s
    test_session.publish("events", codec.new("std_msgs/msg/String", data="gave_up t=1.0s"))
    assert logger.stop() == 0
    with open(path, "rb") as f:
        got = [codec.decode(m.data, "std_msgs/msg/String").data
               for _, _, m in make_reader(f).iter_messages(topics=["/events"])]
    assert "before" in got and "gave_up t=1.0s" in got


def test_sigkill_loses_at_most_the_open_chunk_and_recover_repairs(start_node, test_session, tmp_path):
    path = tmp_path / "killed.mcap"
    test_session.subscribe("diagnostics")
    logger = start_node("logger", params={"out": str(path), "chunk_max_age_s": 0.5, "chunk_size_bytes": 10_000_000})
    logger.expect_exit = None
    cmd = lambda i: codec.new("mmpc_msgs/msg/Command", joint_velocities=[float(i)] + [0.0] * 6)  # noqa: E731
    first, second = 400, 200
    for i in range(first):
        test_session.publish("cmd", cmd(i))
    wait_recorded(test_session, first)
    time.sleep(1.5)  # > chunk_max_age_s: the chunk holding the first batch is closed and on disk
    for i in range(first, first + second):
        test_session.publish("cmd", cmd(i))
    wait_recorded(test_session, first + second)
    assert logger.stop(signal.SIGKILL) == -signal.SIGKILL
    with pytest.raises(Exception):  # no footer: a seeking reader refuses the file
        with open(path, "rb") as f:
            make_reader(f).get_summary()
    res = recover(path, tmp_path / "fixed.mcap")
    assert not res.complete
    got = [codec.decode(s.payload, "mmpc_msgs/msg/Command").joint_velocities[0]
           for s in smp.read_samples(tmp_path / "fixed.mcap", topics=["/cmd"])]
    # what survives is a prefix of what was sent and holds every sample of the closed chunk
    assert got == list(range(len(got))) and len(got) >= first
    with AnyReader([tmp_path / "fixed.mcap"]) as reader:  # the repaired file opens independently
        assert sum(1 for c, _, _ in reader.messages() if c.topic == "/cmd") == len(got)


def test_the_recorded_launch_config_holds_every_included_file():
    """The log keeps the whole graph: default.yaml names scenario_1.yaml, which includes common.yaml."""
    from mmpc.logger.node import _launch_text
    from mmpc.paths import LAUNCH_DIR

    text = _launch_text(str(LAUNCH_DIR / "default.yaml"))
    headers = [line for line in text.splitlines() if line.startswith("# --- ")]
    assert [h.rsplit("/", 1)[-1] for h in headers] == ["common.yaml", "scenario_1.yaml", "default.yaml"]
    assert (LAUNCH_DIR / "common.yaml").read_text() in text


def test_stray_samples_are_reported_on_diagnostics_and_not_written(start_node, test_session, tmp_path):
    path = tmp_path / "stray.mcap"
    test_session.subscribe("diagnostics")
    logger = start_node("logger", params={"out": str(path)})
    test_session.publish("cmd", codec.new("mmpc_msgs/msg/Command"))
    test_session.publish_raw("cmd", b"not cdr", encoding="text/plain")  # would need a schema-less channel
    found = test_session.wait_for_diagnostics(
        lambda st: st.name == "logger: recording" and diagnostics_values(st).get("stray /cmd type_mismatch") == "1", 20)
    assert found.level == 1  # WARN
    assert logger.stop() == 0
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert all(ch.schema_id in summary.schemas for ch in summary.channels.values())
    cmd = [c for c in summary.channels.values() if c.topic == "/cmd"]
    assert len(cmd) == 1 and summary.statistics.channel_message_counts[cmd[0].id] == 1
