"""The recorder's files against what rosbag2 (``ros2 bag info`` / ``ros2 bag play``) needs,
read back with rosbags and ``mcap`` (no ROS 2 here). What rosbag2's MCAP plugin reads
(rosbag2_storage_mcap/src/mcap_storage.cpp, ``read_metadata``): every channel has a schema
(else "Could not find schema for topic"), ``offered_qos_profiles`` parses as its QoS YAML,
``topic_type_hash``, the ``rosbag2`` record's ``serialized_metadata``."""
from __future__ import annotations

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from mmpc.logger.recorder import McapRecorder, RunInfo
from mmpc.msgs import codec, ros2, topics
from mmpc.msgs.samples import random_message

ROBOT = "mm0"
QOS_KEYS = {"history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions"}


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    rng = np.random.default_rng(3)
    path = tmp_path_factory.mktemp("bag") / "run.mcap"
    counts: dict[str, int] = {}
    with McapRecorder(path, RunInfo(robot=ROBOT), fsync=False) as rec:
        t = 1_000
        for gid in (b"a" * 16, b"b" * 16):  # two publishers a topic, still one channel
            for row in topics.TOPICS.values():
                for seq in (1, 2):
                    att = codec.Attachment(seq, t, gid).to_bytes()
                    rec.record(row.key(ROBOT), codec.encoding_for(row.type), att,
                               codec.encode(random_message(row.type, rng)), t)
                    counts[row.ros_name] = counts.get(row.ros_name, 0) + 1
                    t += 7
        rec.record(topics.key("events", ROBOT), "text/plain", None, b"stray", t)  # not written
    return path, counts


def _summary_and_metadata(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        return reader.get_summary(), {m.name: dict(m.metadata) for m in reader.iter_metadata()}


def test_one_channel_per_topic_with_a_schema_each(bag):
    path, counts = bag
    summary, _ = _summary_and_metadata(path)
    assert sorted(ch.topic for ch in summary.channels.values()) == sorted(counts)
    for ch in summary.channels.values():
        schema = summary.schemas[ch.schema_id]
        assert schema.encoding == "ros2msg" and schema.data
        assert ch.message_encoding == "cdr"
        assert summary.statistics.channel_message_counts[ch.id] == counts[ch.topic]
    with AnyReader([path]) as reader:  # rosbags: one connection a topic, types from the schemas
        assert sorted(c.topic for c in reader.connections) == sorted(counts)
        assert {c.topic: c.msgcount for c in reader.connections} == counts


def test_qos_profiles_parse_and_latched_topics_are_transient_local(bag):
    path, _ = bag
    summary, _ = _summary_and_metadata(path)
    by_topic = {ch.topic: ch.metadata for ch in summary.channels.values()}
    for topic, md in by_topic.items():
        (profile,) = yaml.safe_load(md["offered_qos_profiles"])
        assert set(profile) == QOS_KEYS
        assert profile["reliability"] == "reliable" and profile["liveliness"] == "automatic"
        assert profile["deadline"] == {"sec": 9223372036, "nsec": 854775807}
        expected = "transient_local" if topics.topic(topic[1:]).latched else "volatile"
        assert profile["durability"] == expected, topic
    for latched in ("/tf_static", "/robot_description", "/reference"):
        (profile,) = yaml.safe_load(by_topic[latched]["offered_qos_profiles"])
        assert (profile["durability"], profile["history"], profile["depth"]) == ("transient_local", "keep_last", 1)


def test_type_hashes_are_rihs01_of_the_schemas(bag):
    path, _ = bag
    summary, _ = _summary_and_metadata(path)
    for ch in summary.channels.values():
        name = summary.schemas[ch.schema_id].name
        assert ch.metadata["topic_type_hash"] == codec.TYPESTORE.hash_rihs01(name)
        assert ch.metadata["topic_type_hash"].startswith("RIHS01_") and len(ch.metadata["topic_type_hash"]) == 71
    # rmw_zenoh's design document: std_msgs/msg/String
    assert ros2.type_hash("std_msgs/msg/String") == \
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


def test_rosbag2_metadata_record(bag):
    path, counts = bag
    summary, meta = _summary_and_metadata(path)
    bm = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
    assert bm["version"] == 9 and bm["storage_identifier"] == "mcap" and bm["ros_distro"] == "jazzy"
    assert bm["message_count"] == sum(counts.values()) == summary.statistics.message_count
    assert bm["starting_time"]["nanoseconds_since_epoch"] == summary.statistics.message_start_time
    assert bm["duration"]["nanoseconds"] == summary.statistics.message_end_time - summary.statistics.message_start_time
    got = {t["topic_metadata"]["name"]: t for t in bm["topics_with_message_count"]}
    assert {k: v["message_count"] for k, v in got.items()} == counts
    tf_static = got["/tf_static"]["topic_metadata"]
    assert tf_static["type"] == "tf2_msgs/msg/TFMessage" and tf_static["serialization_format"] == "cdr"
    assert tf_static["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert tf_static["type_description_hash"] == ros2.type_hash("tf2_msgs/msg/TFMessage")
    assert bm["relative_file_paths"] == [path.name]
    assert "mmpc.run" in meta and "mmpc.loss" in meta  # the mmpc records stay
