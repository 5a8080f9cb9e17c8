"""The logger beside the real plant and estimator: the file holds what a viewer such as
Foxglove needs to draw the robot (the URDF on /robot_description, a connected /tf tree)."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import defaultdict

import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from test_logger_node import file_metadata, wait_recorded

pytestmark = pytest.mark.slow


def test_file_draws_the_robot(start_node, test_session, tmp_path):
    path = tmp_path / "stack.mcap"
    test_session.subscribe("diagnostics")
    test_session.subscribe("tf")
    logger = start_node("logger", params={"out": str(path)}, seed=3)
    start_node("plant", timing="realtime")
    start_node("estimator", timing="realtime")
    test_session.collect("tf", 20, timeout=60)  # the estimator is running: odom -> base_link -> links
    wait_recorded(test_session, 200)
    assert logger.stop() == 0

    with open(path, "rb") as f:
        decoded = [(ch.topic, msg) for _, ch, _, msg in
                   make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    by_topic = defaultdict(list)
    for t, m in decoded:
        by_topic[t].append(m)
    (description,) = by_topic["/robot_description"]  # recorded once, as a normal channel
    urdf = ET.fromstring(description.data)
    links = {link.get("name") for link in urdf.findall("link")}
    assert "base_link" in links and "ee_link" in links
    assert file_metadata(path)["mmpc.urdf"][0]["text"] == description.data

    # the transform tree of /tf_static + /tf connects every URDF link to the fixed frame
    children = defaultdict(set)
    for m in by_topic["/tf_static"] + by_topic["/tf"]:
        for tr in m.transforms:
            children[tr.header.frame_id].add(tr.child_frame_id)
    reached, todo = set(), ["odom"]
    while todo:
        frame = todo.pop()
        if frame not in reached:
            reached.add(frame)
            todo += children[frame]
    assert links <= reached, f"links without a transform from odom: {sorted(links - reached)}"

    with AnyReader([path]) as reader:  # rosbags decodes every message too
        n = sum(1 for c, _, raw in reader.messages() if reader.deserialize(raw, c.msgtype) is not None)
    assert n == len(decoded)
