"""The recorder core (no zenoh): what it writes, read back by two independent readers."""
from __future__ import annotations

import array
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from mmpc.logger import samples as smp
from mmpc.logger.recorder import CHUNK_MAX_AGE_S, McapRecorder, RunInfo
from mmpc.logger.recover import recover
from mmpc.msgs import codec, topics
from mmpc.msgs.samples import random_message

ROBOT = "mm0"
TABLE_TYPES = sorted({t.type for t in topics.TOPICS.values()})


def plain(obj):
    """Any decoded message (rosbags dataclass or mcap_ros2 namespace) as nested lists/dicts."""
    if hasattr(obj, "__msgtype__"):  # rosbags: the fields of the type definition (no constants)
        return {k: plain(getattr(obj, k)) for k, _ in codec.TYPESTORE.fielddefs[obj.__msgtype__][1]}
    if hasattr(obj, "__slots__") and not isinstance(obj, (str, bytes)):
        return {k: plain(getattr(obj, k)) for k in obj.__slots__}
    if isinstance(obj, (bytes, bytearray, memoryview, array.array, np.ndarray)):
        return [x.item() if isinstance(x, np.generic) else x for x in (obj.tolist() if hasattr(obj, "tolist") else list(obj))]
    if isinstance(obj, (list, tuple)):
        return [plain(x) for x in obj]
    return obj


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _stream(rng, n_per_type=3):
    """(key, encoding, attachment, payload, message) for every table topic (so every type),
    two publishers each, randomly interleaved (each publisher's samples in its own order)."""
    queues = []
    for name, typename in ((t.name, t.type) for t in topics.TOPICS.values()):
        for _ in range(2):
            gid = bytes(rng.integers(0, 256, 16, dtype=np.uint8))
            queue = []
            for seq in range(1, n_per_type + 1):
                msg = random_message(typename, rng)
                att = codec.Attachment(seq, int(rng.integers(1, 2**62)), gid)
                queue.append((topics.key(name, ROBOT), codec.encoding_for(typename), att.to_bytes(), codec.encode(msg), msg))
            queues.append(queue)
    out = []
    while queues:
        i = int(rng.integers(len(queues)))
        out.append(queues[i].pop(0))
        queues = [q for q in queues if q]
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    rng = np.random.default_rng(8)
    stream = _stream(rng)
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    run = RunInfo(robot=ROBOT, seed=42, launch_config_path="launch/x.yaml", launch_config_text="nodes: {}\n",
                  urdf_path="urdf/mmpc.urdf", urdf_text="<robot name='mmpc'/>", git_describe="abc123")
    with McapRecorder(path, run, chunk_size=4096) as rec:
        for i, (key, enc, att, payload, _) in enumerate(stream):
            rec.record(key, enc, att, payload, log_time_ns=2_000_000_000 + i * 10)
    return path, stream


def test_both_readers_decode_every_message_identically(recorded):
    path, stream = recorded
    expected = [(smp.ros_topic(k), payload, plain(m)) for k, _, _, payload, m in stream]
    with AnyReader([path]) as reader:
        got_rb = [(c.topic, bytes(raw), plain(reader.deserialize(raw, c.msgtype)))
                  for c, _, raw in reader.messages()]
    assert got_rb == expected
    with open(path, "rb") as f:
        got_mc = [(ch.topic, bytes(m.data), plain(dec))
                  for _, ch, m, dec in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert got_mc == expected


def test_file_follows_the_ros2_profile(recorded):
    path, _ = recorded
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    assert {ch.message_encoding for ch in summary.channels.values()} == {"cdr"}
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {s.name for s in summary.schemas.values()} == set(TABLE_TYPES)
    for s in summary.schemas.values():  # full definitions: dependencies included
        assert s.data.decode() == codec.msgdef(s.name)
    tf = next(s for s in summary.schemas.values() if s.name == "tf2_msgs/msg/TFMessage").data.decode()
    assert "MSG: geometry_msgs/TransformStamped" in tf and "MSG: builtin_interfaces/Time" in tf
    assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
    assert len(summary.chunk_indexes) > 1
    topics_seen = {ch.topic for ch in summary.channels.values()}
    assert "/joint_states" in topics_seen and "/ground_truth/ee_pose" in topics_seen
    # one channel per topic (two publishers each), as rosbag2 writes a bag
    assert sorted(ch.topic for ch in summary.channels.values()) == sorted(t.ros_name for t in topics.TOPICS.values())
    assert all(ch.schema_id in summary.schemas for ch in summary.channels.values())  # a schema on every channel


def test_samples_rebuild_exactly(recorded):
    path, stream = recorded
    got = list(smp.read_samples(path))
    assert [(s.key, s.encoding, s.attachment, s.payload) for s in got] == [(k, e, a, p) for k, e, a, p, _ in stream]
    assert all(s.publish_time_ns == codec.Attachment.from_bytes(s.attachment).source_timestamp_ns for s in got)
    assert [s.log_time_ns for s in got] == [2_000_000_000 + i * 10 for i in range(len(stream))]
    only = list(smp.read_samples(path, topics=["/cmd", topics.key("tf", ROBOT)]))
    assert {s.topic for s in only} == {"/cmd", "/tf"}


def test_metadata_records(recorded):
    path, stream = recorded
    with open(path, "rb") as f:
        meta = {}
        for m in make_reader(f).iter_metadata():
            meta.setdefault(m.name, []).append(m.metadata)
    run = meta["mmpc.run"][0]
    assert run["seed"] == "42" and run["robot"] == ROBOT and run["git_describe"] == "abc123"
    assert run["mmpc_version"] == __import__("mmpc").__version__
    assert meta["mmpc.launch_config"][0] == {"path": "launch/x.yaml", "text": "nodes: {}\n"}
    assert meta["mmpc.urdf"][0]["text"] == "<robot name='mmpc'/>"
    final = meta["mmpc.loss"][-1]
    assert final["final"] == "true" and final["lost"] == "0" and final["received"] == str(len(stream))


def test_sequence_gaps_and_reordering_are_counted(tmp_path):
    gid_a, gid_b = b"A" * 16, b"B" * 16
    enc = codec.encoding_for("std_msgs/msg/String")
    payload = codec.encode(codec.new("std_msgs/msg/String", data="x"))
    sent = [(gid_a, s) for s in (5, 6, 9, 10, 14)] + [(gid_b, s) for s in (1, 2, 3, 2, 4, 8)]
    # expected, counted by hand: A lost 7,8 and 11,12,13 = 5; B lost 5,6,7 = 3, one out of order
    with McapRecorder(tmp_path / "g.mcap") as rec:
        for i, (gid, s) in enumerate(sent):
            rec.record("mmpc/mm0/events", enc, codec.Attachment(s, i, gid).to_bytes(), payload, i + 1)
        loss = {s.gid: s for s in rec.loss()}
        assert rec.take_new_losses() == (8, 0) and rec.take_new_losses() == (0, 0)   # reported once
    assert (loss[gid_a.hex()].lost, loss[gid_a.hex()].out_of_order, loss[gid_a.hex()].received) == (5, 0, 5)
    assert (loss[gid_b.hex()].lost, loss[gid_b.hex()].out_of_order) == (3, 1)
    with open(tmp_path / "g.mcap", "rb") as f:
        final = [m for m in make_reader(f).iter_metadata() if m.name == "mmpc.loss"][-1].metadata
    assert final["lost"] == "8" and final["out_of_order"] == "1"
    streams = {s["gid"]: s for s in json.loads(final["streams"])}
    assert streams[gid_a.hex()]["lost"] == 5 and streams[gid_a.hex()]["topic"] == "/events"


def test_sequences_beyond_uint32_and_odd_attachments_round_trip(tmp_path):
    enc = codec.encoding_for("std_msgs/msg/String")
    p = codec.encode(codec.new("std_msgs/msg/String", data="y"))
    gid = bytes(range(16))
    atts = [codec.Attachment(s, 77 + s, gid).to_bytes() for s in (2**32 - 2, 2**32 - 1, 2**32, 2**32 + 1, 2**40)]
    odd = [None, b"\x01\x02\x03"]  # no attachment, a foreign one
    with McapRecorder(tmp_path / "s.mcap") as rec:
        for i, a in enumerate(atts + odd):
            rec.record("mmpc/mm0/events", enc, a, p, 10 + i)
        assert rec.foreign_attachments == 1
        assert rec.loss()[0].lost == 2**40 - 2**32 - 2
    got = list(smp.read_samples(tmp_path / "s.mcap"))
    assert [s.attachment for s in got] == atts + [None, None]  # the foreign one is not kept (documented)
    assert all(s.payload == p for s in got)


def test_samples_without_a_schema_are_counted_not_written(tmp_path):
    """A channel without a schema makes ``ros2 bag info`` refuse the file: such samples are
    counted by reason and left out, the rest of the file is intact."""
    events = codec.encode(codec.new("std_msgs/msg/String", data="ok"))
    with McapRecorder(tmp_path / "u.mcap") as rec:
        rec.record("mmpc/mm0/custom/thing", "application/cdr;acme_msgs/msg/Thing", None, b"\x00\x01\x00\x00abc", 5)
        rec.record("mmpc/mm0/raw", "text/plain", None, b"hello", 6)
        rec.record("mmpc/mm0/events", codec.encoding_for("std_msgs/msg/String"), None, events, 7)
        rec.record("mmpc/mm0/events", codec.encoding_for("std_msgs/msg/Int32"), None, b"\x00\x01\x00\x00\x01\x00\x00\x00", 8)
        assert rec.stray == {"/custom/thing unknown_type": 1, "/raw no_type": 1, "/events type_mismatch": 1}
        assert rec.messages == 1 and rec.take_new_losses() == (0, 3)
        # a stray sample is no gap in its publisher's sequence
        att = lambda seq: codec.Attachment(seq, seq, b"s" * 16).to_bytes()  # noqa: E731
        rec.record("mmpc/mm0/events", codec.encoding_for("std_msgs/msg/String"), att(1), events, 9)
        rec.record("mmpc/mm0/events", "text/plain", att(2), b"stray", 10)
        rec.record("mmpc/mm0/events", codec.encoding_for("std_msgs/msg/String"), att(3), events, 11)
        assert [(s.received, s.lost) for s in rec.loss()] == [(3, 0)] and rec.messages == 3
    got = list(smp.read_samples(tmp_path / "u.mcap"))
    assert [(s.topic, s.key, s.encoding, s.payload) for s in got] == [
        ("/events", "mmpc/mm0/events", "application/cdr;std_msgs/msg/String", events)] * 3
    with open(tmp_path / "u.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        final = [m for m in reader.iter_metadata() if m.name == "mmpc.loss"][-1].metadata
    assert [ch.topic for ch in summary.channels.values()] == ["/events"]
    assert json.loads(final["stray"]) == {"/custom/thing unknown_type": 1, "/events type_mismatch": 2, "/raw no_type": 1}


def test_ros2_wire_samples_without_encoding_take_the_type_from_the_key(tmp_path):
    from mmpc.msgs import ros2

    wire = ros2.Ros2Wire("mm0", 3)
    row = topics.topic("cmd")
    msg = codec.new("mmpc_msgs/msg/Command", fallback=1)
    att = codec.Attachment(1, 5, b"G" * 16).to_bytes()
    with McapRecorder(tmp_path / "r.mcap") as rec:
        rec.record(wire.key(row), "zenoh/bytes", att, codec.encode(msg), 10)
        assert rec.stray == {}
    (s,) = smp.read_samples(tmp_path / "r.mcap")
    assert (s.topic, s.key, s.encoding, s.type_name, s.attachment) == ("/cmd", wire.key(row), "zenoh/bytes", row.type, att)
    with AnyReader([tmp_path / "r.mcap"]) as reader:
        (c,) = reader.connections
        assert [reader.deserialize(raw, c.msgtype).fallback for _, _, raw in reader.messages()] == [1]


def test_log_times_are_made_strictly_increasing(tmp_path):
    enc = codec.encoding_for("std_msgs/msg/String")
    with McapRecorder(tmp_path / "t.mcap") as rec:
        for i, t in enumerate([50, 50, 40, 60]):
            rec.record("mmpc/mm0/events", enc, None, codec.encode(codec.new("std_msgs/msg/String", data=str(i))), t)
    got = list(smp.read_samples(tmp_path / "t.mcap"))
    assert [s.log_time_ns for s in got] == [50, 51, 52, 60]
    assert [codec.decode(s.payload, "std_msgs/msg/String").data for s in got] == ["0", "1", "2", "3"]


def test_old_chunk_is_closed_on_tick_and_survives_a_cut(tmp_path):
    """With large chunks, only the age rule closes them: what was closed survives a kill."""
    clock = FakeClock()
    path = tmp_path / "k.mcap"
    enc = codec.encoding_for("std_msgs/msg/String")
    rec = McapRecorder(path, chunk_size=10**9, clock=clock, fsync=False)
    pay = [codec.encode(codec.new("std_msgs/msg/String", data=f"m{i}")) for i in range(30)]
    for i in range(20):
        rec.record("mmpc/mm0/events", enc, None, pay[i], 1 + i)
        rec.tick()  # too young: nothing is closed
    size_before = path.stat().st_size
    clock.t += CHUNK_MAX_AGE_S
    rec.tick()  # now the chunk is closed and written
    assert path.stat().st_size > size_before
    for i in range(20, 30):
        rec.record("mmpc/mm0/events", enc, None, pay[i], 1 + i)
    # simulate SIGKILL: the process dies without close(); copy the file as it is on disk
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes())
    res = recover(cut, tmp_path / "fixed.mcap")
    assert [s.payload for s in smp.read_samples(tmp_path / "fixed.mcap")] == pay[:20]
    assert res.messages == 20
    rec.close()
    assert [s.payload for s in smp.read_samples(path)] == pay


def test_run_path_names_one_new_file_a_run(tmp_path):
    from datetime import datetime

    from mmpc.logger.node import run_path
    from mmpc.logger.recorder import RecorderError

    when = datetime(2025, 3, 4, 5, 6, 7)
    first = run_path(str(tmp_path / "runs"), when)
    assert first == tmp_path / "runs" / "run_20250304-050607.mcap"
    first.write_bytes(b"")
    assert run_path(str(tmp_path / "runs"), when).name == "run_20250304-050607_2.mcap"
    explicit = tmp_path / "x" / "demo.mcap"
    assert run_path(str(explicit)) == explicit and explicit.parent.is_dir()
    explicit.write_bytes(b"")
    with pytest.raises(RecorderError, match="never overwrites"):
        run_path(str(explicit))
