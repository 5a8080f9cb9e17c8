"""The codec: CDR round trips of every type in the table, encodings, attachments, validation."""
import math
import struct

import numpy as np
import pytest
import zenoh
from zenoh.ext import Int64, z_serialize

from mmpc.errors import MessageError
from mmpc.msgs import codec, samples, topics
from mmpc.msgs.codec import Attachment

TYPES = sorted({t.type for t in topics.TOPICS.values()})


@pytest.mark.parametrize("typename", TYPES)
def test_every_table_type_round_trips(typename):
    rng = np.random.default_rng(abs(hash(typename)) % 2**32)
    for _ in range(20):
        msg = samples.random_message(typename, rng)
        data = codec.encode(msg)
        back = codec.decode(data, typename)
        assert codec.to_plain(back) == codec.to_plain(msg)
        assert codec.encode(back) == data
        assert back.__msgtype__ == typename


def test_cdr_is_little_endian_with_encapsulation_header():
    # An independent check of the byte layout of a small message: std_msgs/String "ab" is the
    # CDR_LE encapsulation header 00 01 00 00, uint32 length 3 (with the NUL), "ab\0".
    data = codec.encode(codec.new("std_msgs/msg/String", data="ab"))
    assert data == b"\x00\x01\x00\x00" + struct.pack("<I", 3) + b"ab\x00"


def test_command_layout_matches_its_definition():
    cmd = codec.new("mmpc_msgs/msg/Command", header=codec.header(1_500_000_000, "base_link"),
                    state_stamp=codec.ns_to_time(1_400_000_000), base_twist=[0.1, -0.2, 0.3],
                    joint_velocities=np.arange(7) / 10, fallback=codec.msg_class("mmpc_msgs/msg/Command").FALLBACK_SHIFTED)
    data = codec.encode(cmd)
    body = data[4:]
    sec, nsec, n = struct.unpack_from("<iII", body, 0)
    assert (sec, nsec) == (1, 500_000_000)
    frame = body[12:12 + n]
    assert frame == b"base_link\x00"
    off = 12 + n
    off += (-off) % 4
    assert struct.unpack_from("<iI", body, off) == (1, 400_000_000)
    off += 8  # float64 arrays align to 8 in CDR (relative to the body)
    off += (-off) % 8
    assert struct.unpack_from("<3d", body, off) == (0.1, -0.2, 0.3)
    assert struct.unpack_from("<7d", body, off + 24) == tuple(np.arange(7) / 10)
    assert body[off + 80] == 1 and len(body) == off + 81


def test_project_constants():
    cmd = codec.msg_class("mmpc_msgs/msg/Command")
    assert (cmd.FALLBACK_NONE, cmd.FALLBACK_SHIFTED, cmd.FALLBACK_ZERO) == (0, 1, 2)


def test_every_field_of_the_project_messages_is_documented():
    for path in sorted(codec.MSG_DIR.glob("*.msg")):
        lines = path.read_text().splitlines()
        is_field = [bool(ln.strip()) and not ln.lstrip().startswith("#") and "=" not in ln for ln in lines]
        for i, line in enumerate(lines):
            if is_field[i]:
                j = i - 1
                while j >= 0 and is_field[j]:  # a group of fields may share one comment
                    j -= 1
                assert j >= 0 and lines[j].lstrip().startswith("#"), f"{path.name}: field '{line}' has no comment"


def test_decode_refuses_garbage_and_truncation():
    good = codec.encode(samples.random_message("mmpc_msgs/msg/Command", np.random.default_rng(1)))
    for bad in (b"", b"\x00\x01", b"garbage!", good[:-1], good + b"\x00" * 9, bytes(len(good))):
        with pytest.raises(MessageError, match="mmpc_msgs/msg/Command"):
            codec.decode(bad, "mmpc_msgs/msg/Command")


def test_encodings():
    assert codec.encoding_for("sensor_msgs/msg/JointState") == "application/cdr;sensor_msgs/msg/JointState"
    # the string zenoh itself builds from APPLICATION_CDR with a schema
    assert str(zenoh.Encoding.APPLICATION_CDR.with_schema("a/msg/B")) == codec.encoding_for("a/msg/B")
    assert codec.typename_of("application/cdr;a/msg/B") == "a/msg/B"
    for other in ("application/cdr", "application/json;a/msg/B", "zenoh/bytes", ""):
        assert codec.typename_of(other) is None


def test_attachment_is_rmw_zenoh_layout():
    gid = bytes(range(100, 116))
    att = Attachment(7, 1_700_000_000_123_456_789, gid)
    # rmw_zenoh writes it with zenoh-ext's serializer: int64, int64, then std::array<uint8_t,16>
    # (a sequence: LEB128 length then the bytes). zenoh-python's serializer is the reference here.
    reference = z_serialize((Int64(7), Int64(1_700_000_000_123_456_789), gid)).to_bytes()
    assert att.to_bytes() == reference and len(reference) == 33
    assert Attachment.from_bytes(reference) == att


def test_attachment_refuses_bad_bytes():
    for bad in (None, b"", bytes(32), bytes(34), bytes(16) + b"\x0f" + bytes(16)):
        with pytest.raises(MessageError, match="attachment"):
            Attachment.from_bytes(bad)


def test_find_non_finite_names_the_field():
    cmd = codec.new("mmpc_msgs/msg/Command")
    assert codec.find_non_finite(cmd) is None
    cmd.joint_velocities[4] = np.nan
    assert codec.find_non_finite(cmd) == "joint_velocities[4]=nan"
    path = codec.new("nav_msgs/msg/Path", poses=[codec.new("geometry_msgs/msg/PoseStamped") for _ in range(3)])
    path.poses[2].pose.position.z = -math.inf
    assert codec.find_non_finite(path) == "poses[2].pose.position.z=-inf"
    stats = codec.new("mmpc_msgs/msg/SolverStats", cost=math.inf)
    assert codec.find_non_finite(stats) == "cost=inf"
    js = codec.new("sensor_msgs/msg/JointState", position=[0.0, 1.0], effort=np.array([np.nan]))
    assert codec.find_non_finite(js) == "effort[0]=nan"
    tf = samples.random_message("tf2_msgs/msg/TFMessage", np.random.default_rng(3))
    tf.transforms = tf.transforms or [codec.new("geometry_msgs/msg/TransformStamped")]
    tf.transforms[-1].transform.rotation.x = np.nan
    assert codec.find_non_finite(tf).endswith("transform.rotation.x=nan")


def test_time_conversions():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_700_000_000_123_456_789):
        t = codec.ns_to_time(ns)
        assert 0 <= t.nanosec < 1_000_000_000 and codec.time_to_ns(t) == ns
    assert codec.stamp_ns_of(codec.new("geometry_msgs/msg/PoseStamped", header=codec.header(42))) == 42
    assert codec.stamp_ns_of(codec.new("rosgraph_msgs/msg/Clock", clock=codec.ns_to_time(43))) == 43
    assert codec.stamp_ns_of(codec.new("std_msgs/msg/String")) is None


def test_new_refuses_unknown_fields_and_types():
    with pytest.raises(MessageError, match="no field 'speed'"):
        codec.new("mmpc_msgs/msg/Command", speed=1.0)
    with pytest.raises(MessageError, match="unknown message type"):
        codec.new("mmpc_msgs/msg/Nope")


def test_msgdef_has_dependencies():
    text = codec.msgdef("mmpc_msgs/msg/RobotState")
    assert text.startswith("std_msgs/Header header")
    assert "MSG: builtin_interfaces/Time" in text and "float64[9] theta_world_ee" in text
