"""The ROS 2 wire profile against rmw_zenoh's published formats, then on a running stack.

Fixtures: the examples of rmw_zenoh's ``docs/design.md`` (ros2/rmw_zenoh, "Topic and Service
name mapping to Zenoh key expressions" and "Graph Cache"), rebuilt with ``mmpc.msgs.ros2``.
Then a whole stack started with ``wire: ros2`` is checked from the outside by
``tests/ros2_client.py``, a client that imports no mmpc code and follows rmw_zenoh's
conventions only (liveliness graph, keys from the tokens, rosbags to decode, an rmw_zenoh
style transient-local publisher for the goal). No ROS 2 installation exists here: what a
real ``ros2`` CLI would do is what that client does by hand.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from mmpc.msgs import codec, ros2, topics
from mmpc.msgs.layout import Layout
from mmpc.msgs.topics import Topic
from mmpc.paths import LAUNCH_DIR, REPO_ROOT
from mmpc.runtime.inputs import Received, TopicChecker
from mmpc.runtime.processes import free_port, mmpc_command

# rmw_zenoh docs/design.md, verbatim
DESIGN_KEY_CHATTER = "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DESIGN_KEY_ROBOT1 = "0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DESIGN_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
DESIGN_SUB = ("@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
              "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,")
DESIGN_PUB = ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
              "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,")


def test_keys_of_the_design_document():
    assert ros2.topic_key(0, "/chatter", "std_msgs/msg/String") == DESIGN_KEY_CHATTER
    chatter = Topic("chatter", "std_msgs/msg/String", "talker", "", "")
    assert ros2.Ros2Wire("robot1", 0).key(chatter) == DESIGN_KEY_ROBOT1
    assert ros2.parse_key(DESIGN_KEY_ROBOT1) == ros2.Ros2Key(
        0, "robot1", "chatter", "std_msgs/msg/String", "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")
    assert ros2.parse_key("mmpc/mm0/cmd") is None


def test_liveliness_tokens_of_the_design_document():
    assert ros2.node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener") == DESIGN_NODE
    sub_qos = ros2.Qos(history="keep_last", depth=10)  # rclcpp's default subscription, on rmw_zenoh
    pub_qos = ros2.Qos(history="keep_last", depth=7)  # demo_nodes_cpp's talker: KeepLast(7)
    assert ros2.endpoint_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, "MS", "/", "listener", "/chatter",
                               "std_msgs/msg/String", sub_qos) == DESIGN_SUB
    assert ros2.endpoint_token(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "MP", "/", "talker", "/chatter",
                               "std_msgs/msg/String", pub_qos) == DESIGN_PUB


def test_qos_encodings():
    # qos_to_keyexpr: fields equal to rmw_zenoh's defaults (reliable, volatile, keep_last 42) empty;
    # rmw enums: TRANSIENT_LOCAL = 1, BEST_EFFORT = 2, KEEP_ALL = 2
    assert ros2.qos_keyexpr(ros2.RMW_ZENOH_DEFAULT) == "::,:,:,:,,"
    assert ros2.qos_keyexpr(ros2.qos_of(topics.topic("tf_static"))) == ":1:,1:,:,:,,"
    assert ros2.qos_keyexpr(ros2.qos_of(topics.topic("cmd"))) == "::2,:,:,:,,"
    assert ros2.qos_keyexpr(ros2.Qos(reliability="best_effort", depth=5)) == "2::,5:,:,:,,"
    (prof,) = yaml.safe_load(ros2.qos_yaml([ros2.qos_of(topics.topic("robot_description"))]))
    assert (prof["durability"], prof["history"], prof["depth"], prof["reliability"]) == \
        ("transient_local", "keep_last", 1, "reliable")


def test_every_table_topic_has_a_ros2_key_and_hash():
    layout = Layout("ros2", "mm0", 5)
    for t in topics.TOPICS.values():
        key = layout.key(t)
        parsed = ros2.parse_key(key)
        assert parsed == ros2.Ros2Key(5, "mm0", t.name, t.type, codec.TYPESTORE.hash_rihs01(t.type)), key
        assert layout.encoding(t) is None
    assert Layout("mmpc", "mm0").key(topics.topic("cmd")) == "mmpc/mm0/cmd"


def test_samples_without_encoding_are_accepted_when_the_key_names_the_type():
    payload = codec.encode(codec.new("std_msgs/msg/String", data="x"))
    att = codec.Attachment(1, 1, b"g" * 16).to_bytes()
    typed = TopicChecker("events", "std_msgs/msg/String", typed_key=True)
    assert isinstance(typed.check(payload, "zenoh/bytes", att, "0/mm0/events/x/y"), Received)
    plain = TopicChecker("events", "std_msgs/msg/String")
    assert plain.check(payload, "zenoh/bytes", att, "mmpc/mm0/events").reason == "wrong_type"
    assert typed.check(payload, "application/cdr;std_msgs/msg/Int32", codec.Attachment(2, 2, b"g" * 16).to_bytes(),
                       "0/mm0/events/x/y").reason == "wrong_type"


@pytest.mark.slow
def test_a_ros2_client_sees_the_running_stack_and_drives_it(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "ros2.mcap"
    launch = subprocess.Popen(
        mmpc_command("launch", str(LAUNCH_DIR / "default.yaml"), "--set", "wire=ros2", "--set", "ros_domain_id=7",
                     "--set", f"router.endpoint={endpoint}", "--set", f"nodes.logger.params.out={out}"),
        stdout=open(tmp_path / "launch.log", "wb"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        client = subprocess.run(
            [sys.executable, str(Path(__file__).with_name("ros2_client.py")), "--connect", endpoint, "--domain", "7",
             "--msg-dir", str(REPO_ROOT / "msgs" / "msg"), "--timeout-s", "150"],
            capture_output=True, text=True, timeout=240)
    finally:
        launch.send_signal(signal.SIGINT)
        launch.wait(60)
    log = (tmp_path / "launch.log").read_text(errors="replace")
    assert client.returncode == 0, client.stderr[-3000:] + log[-3000:]
    r = json.loads(client.stdout)
    assert r["mmpc_imported"] is False
    # ros2 node list / ros2 topic list, from the liveliness tokens
    assert {"/mm0/plant", "/mm0/estimator", "/mm0/planner", "/mm0/logger"} <= set(r["nodes"])
    for t in topics.TOPICS.values():
        if t.publisher in ("plant", "estimator", "planner"):
            assert f"MP /mm0/{t.name} {t.publisher}" in r["raw_tokens"], t.name
            assert f"/mm0/{t.name} [{t.type}]" in r["topics"]
    assert r["qos"]["MP /mm0/tf_static"] == r["qos"]["MP /mm0/robot_description"] == ":1:,1:,:,:,,"  # transient local
    assert r["qos"]["MS /mm0/reference"] == ":1:,1:,:,:,," and r["qos"]["MP /mm0/robot_state"] == "::2,:,:,:,,"
    assert all(r["hash_ok"].values())
    # echo: the key rebuilt from the token, no encoding, rmw_zenoh's attachment, decoded by rosbags
    assert r["robot_state_key"] == Layout("ros2", "mm0", 7).key(topics.topic("robot_state"))
    assert r["robot_state"]["encoding"] == "zenoh/bytes" and r["robot_state"]["attachment_len"] == 33
    assert len(r["robot_state"]["q"]) == 7
    assert "ee_link" in r["tf_static_frames"]  # late joiner of a transient-local topic got the history
    assert r["goal_reached"], r  # the goal published as rmw_zenoh would reached the planner and the robot
    assert "(reference topic)" in log
    # the log of a ros2-wire run: one channel per topic, schemas, QoS, nothing stray
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        loss = [m.metadata for m in reader.iter_metadata() if m.name == "mmpc.loss"][-1]
    chans = {ch.topic: ch for ch in summary.channels.values()}
    assert len(chans) == len(summary.channels) and "/robot_state" in chans and "/reference" in chans
    assert all(ch.schema_id in summary.schemas for ch in chans.values())
    assert yaml.safe_load(chans["/tf_static"].metadata["offered_qos_profiles"])[0]["durability"] == "transient_local"
    assert json.loads(loss["stray"]) == {}


def test_launch_file_wire_settings_are_validated():
    from mmpc.errors import ConfigError
    from mmpc.runtime.launch_file import load_launch_file

    plan = load_launch_file(LAUNCH_DIR / "default.yaml", {"wire": "ros2", "ros_domain_id": 9})
    assert (plan.spec.wire, plan.spec.ros_domain_id) == ("ros2", 9)
    assert load_launch_file(LAUNCH_DIR / "default.yaml").spec.wire == "mmpc"  # the default
    with pytest.raises(ConfigError, match="ros_domain_id"):
        load_launch_file(LAUNCH_DIR / "default.yaml", {"ros_domain_id": 233})
    with pytest.raises(ConfigError, match="wire"):
        load_launch_file(LAUNCH_DIR / "default.yaml", {"wire": "dds"})
    with pytest.raises(ConfigError, match="security"):  # the ACL knows mmpc keys only
        load_launch_file(LAUNCH_DIR / "multihost" / "robot.yaml", {"wire": "ros2"})


def test_nodes_on_the_ros2_wire_declare_rmw_zenoh_tokens(zenoh_router, robot_name):
    """A node in this process on the ros2 wire: its tokens, as a liveliness get sees them."""
    import threading
    import time

    from mmpc.runtime.node import NodeContext
    from mmpc.runtime.session import ZenohParams, open_session
    from mmpc.runtime.testnodes import Echo, EchoParams

    ctx = NodeContext(instance="echo", kind="echo", robot=robot_name, wire="ros2", domain_id=4,
                      zenoh=ZenohParams(connect=[zenoh_router.endpoint]))
    node = Echo(EchoParams(), ctx)
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    session = open_session(ZenohParams(connect=[zenoh_router.endpoint]))
    try:
        deadline, tokens = time.monotonic() + 20, set()
        while time.monotonic() < deadline and not any("/MS/" in t for t in tokens):
            tokens = {str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/4/**", timeout=1.0) if r.ok}
            time.sleep(0.1)
        zid = str(node.session.info.zid())
        wire = ros2.Ros2Wire(robot_name, 4)
        expected = {wire.node_token(zid, 0, "echo")}
        expected |= {wire.endpoint_token(zid, 0, i + 1, ros2.ENTITY_PUBLISHER, "echo", topics.topic(t))
                     for i, t in enumerate(["events", "diagnostics"])}
        assert expected <= tokens, sorted(tokens)
        subs = [t for t in tokens if f"/MS/%/%{robot_name}/echo/%{robot_name}%bench%ping/" in t]
        assert len(subs) == 1 and subs[0].endswith("/::2,:,:,:,,")
    finally:
        node.request_stop()
        thread.join(10)
        session.close()
    assert not thread.is_alive()
