"""The live view: a Foxglove WebSocket client (the protocol by hand: advertise, subscribe,
message data) receives the stack's /tf and /robot_state and decodes them; the core routes
samples to channels with their ros2msg schemas."""
from __future__ import annotations

import base64
import hashlib
import json
import os
import signal
import socket
import struct
import subprocess
import time

import numpy as np
import pytest

from mmpc.msgs import codec, ros2, topics
from mmpc.msgs.samples import random_message
from mmpc.paths import LAUNCH_DIR
from mmpc.runtime.processes import free_port, mmpc_command
from mmpc.viewer.core import Bridge

_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"


class WsClient:
    """The smallest RFC 6455 client: handshake with a subprotocol, masked text out, frames in."""

    def __init__(self, host: str, port: int, subprotocol: str = "foxglove.sdk.v1", timeout_s: float = 10.0):
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.sock = socket.create_connection((host, port), timeout=timeout_s)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           f"Sec-WebSocket-Protocol: {subprotocol}\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        lines = head.decode().split("\r\n")
        assert lines[0].split()[1] == "101", lines[0]
        headers = {k.lower(): v.strip() for k, _, v in (line.partition(":") for line in lines[1:] if line)}
        accept = base64.b64encode(hashlib.sha1((key + _GUID).encode()).digest()).decode()
        assert headers["sec-websocket-accept"] == accept and headers["sec-websocket-protocol"] == subprotocol

    def _read(self, n: int) -> bytes:
        out = b""
        while len(out) < n:
            chunk = self.sock.recv(n - len(out))
            if not chunk:
                raise ConnectionError("closed")
            out += chunk
        return out

    def recv(self) -> tuple[int, bytes]:
        """(opcode, payload) of the next complete message (1 text, 2 binary)."""
        data, opcode = b"", None
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack(">H", self._read(2))
            elif n == 127:
                (n,) = struct.unpack(">Q", self._read(8))
            mask = self._read(4) if b1 & 0x80 else None
            chunk = self._read(n)
            if mask:
                chunk = bytes(c ^ mask[i % 4] for i, c in enumerate(chunk))
            op = b0 & 0x0F
            if op == 9:  # ping: answer, go on
                self._send(10, chunk)
                continue
            opcode = op if op else opcode
            data += chunk
            if b0 & 0x80:
                return opcode, data

    def _send(self, opcode: int, payload: bytes) -> None:
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | opcode]) + (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n))
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(payload)))

    def send_json(self, obj) -> None:
        self._send(1, json.dumps(obj).encode())

    def close(self) -> None:
        self.sock.close()


def test_bridge_routes_by_key_and_keeps_latched():
    b = Bridge()
    tf_static = codec.encode(codec.new("tf2_msgs/msg/TFMessage"))
    spec, new = b.route("mmpc/mm0/tf_static", codec.encoding_for("tf2_msgs/msg/TFMessage"), tf_static)
    assert new and spec.topic == "/tf_static" and spec.latched and spec.schema == codec.msgdef("tf2_msgs/msg/TFMessage")
    assert b.latched_last == {"/tf_static": tf_static}
    key = ros2.Ros2Wire("mm0", 0).key(topics.topic("robot_state"))  # the ROS 2 wire: no encoding, type in the key
    spec, new = b.route(key, "zenoh/bytes", b"x")
    assert new and (spec.topic, spec.type_name, spec.latched) == ("/robot_state", "mmpc_msgs/msg/RobotState", False)
    assert b.route(key, "zenoh/bytes", b"y")[1] is False
    assert b.route("mmpc/mm0/raw", "text/plain", b"z") is None
    assert b.route("mmpc/mm0/tf_static", codec.encoding_for("std_msgs/msg/String"), b"w") is None
    assert b.skipped == {"/raw no_type": 1, "/tf_static type_mismatch": 1}


def test_a_foxglove_client_receives_and_decodes_tf_and_robot_state(start_node, test_session):
    port = free_port()
    rng = np.random.default_rng(5)
    latched = random_message("tf2_msgs/msg/TFMessage", rng)
    test_session.publish("tf_static", latched)  # before the viewer starts: it asks with a get
    viewer = start_node("viewer", params={"port": port}, wait=False)
    deadline, answered = time.monotonic() + 60, 0
    while not answered:  # answer its get (it may arrive after its liveliness token is seen)
        assert viewer.alive() and time.monotonic() < deadline, viewer.output()
        answered = test_session.outbox("tf_static").serve_queries()
        time.sleep(0.02)
    viewer.wait_ready(test_session, 60)
    sent = {"/tf": [], "/robot_state": []}

    def publish_some():
        for topic, typename in (("tf", "tf2_msgs/msg/TFMessage"), ("robot_state", "mmpc_msgs/msg/RobotState")):
            msg = random_message(typename, rng)
            test_session.publish(topic, msg)
            sent["/" + topic].append(codec.encode(msg))

    publish_some()  # the viewer advertises a channel with its first sample
    ws = WsClient("127.0.0.1", port)
    try:
        channels: dict[str, dict] = {}
        server_info = None
        deadline = time.monotonic() + 20
        while not {"/tf", "/robot_state", "/tf_static"} <= set(channels):
            assert time.monotonic() < deadline, channels
            op, data = ws.recv()
            if op == 1:
                m = json.loads(data)
                if m["op"] == "serverInfo":
                    server_info = m
                elif m["op"] == "advertise":
                    channels.update({c["topic"]: c for c in m["channels"]})
        assert server_info is not None and server_info["name"].startswith("mmpc ")
        for topic, typename in (("/tf", "tf2_msgs/msg/TFMessage"), ("/robot_state", "mmpc_msgs/msg/RobotState")):
            c = channels[topic]
            assert (c["encoding"], c["schemaName"], c["schemaEncoding"]) == ("cdr", typename, "ros2msg")
            assert c["schema"] == codec.msgdef(typename)  # the schema as recorded, dependencies included
        subs = {1: "/tf", 2: "/robot_state", 3: "/tf_static"}
        ws.send_json({"op": "subscribe", "subscriptions": [{"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()]})
        time.sleep(0.5)
        first_new = {t: len(v) for t, v in sent.items()}
        for _ in range(3):
            publish_some()
        got: dict[str, list[bytes]] = {"/tf": [], "/robot_state": [], "/tf_static": []}
        deadline = time.monotonic() + 20
        while not (len(got["/tf"]) >= 3 and len(got["/robot_state"]) >= 3 and got["/tf_static"]):
            assert time.monotonic() < deadline, {k: len(v) for k, v in got.items()}
            op, data = ws.recv()
            if op == 2 and data[0] == 0x01:  # messageData: opcode, uint32 subscription id, uint64 log time, payload
                (sub_id, _log_time) = struct.unpack_from("<IQ", data, 1)
                got[subs[sub_id]].append(data[13:])
        for topic, typename in (("/tf", "tf2_msgs/msg/TFMessage"), ("/robot_state", "mmpc_msgs/msg/RobotState")):
            assert got[topic][-3:] == sent[topic][first_new[topic]:][-3:]  # passed through byte for byte
            decoded = codec.decode(got[topic][-1], typename)
            assert codec.to_plain(decoded) == codec.to_plain(codec.decode(sent[topic][-1], typename))
        assert codec.to_plain(codec.decode(got["/tf_static"][0], "tf2_msgs/msg/TFMessage")) == codec.to_plain(latched)
    finally:
        ws.close()


@pytest.mark.slow
def test_the_running_stack_in_a_foxglove_client(tmp_path):
    """The whole stack (default launch file, viewer enabled) seen through the WebSocket."""
    router_port, ws_port = free_port(), free_port()
    launch = subprocess.Popen(
        mmpc_command("launch", str(LAUNCH_DIR / "default.yaml"), "--set", f"router.endpoint=tcp/127.0.0.1:{router_port}",
                     "--set", "nodes.viewer.enabled=true", "--set", f"nodes.viewer.params.port={ws_port}",
                     "--set", f"nodes.logger.params.out={tmp_path / 'run.mcap'}"),
        stdout=open(tmp_path / "launch.log", "wb"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        ws = WsClient("127.0.0.1", ws_port, timeout_s=60)
        channels: dict[str, dict] = {}
        deadline = time.monotonic() + 60
        want = {"/tf", "/robot_state", "/tf_static", "/robot_description", "/predicted_path"}
        while not want <= set(channels):
            assert time.monotonic() < deadline, sorted(channels)
            op, data = ws.recv()
            if op == 1 and (m := json.loads(data))["op"] == "advertise":
                channels.update({c["topic"]: c for c in m["channels"]})
        subs = {i + 1: t for i, t in enumerate(sorted(want))}
        ws.send_json({"op": "subscribe", "subscriptions": [{"id": i, "channelId": channels[t]["id"]} for i, t in subs.items()]})
        got: dict[str, list[bytes]] = {t: [] for t in want}
        while not all(len(got[t]) >= (1 if t in ("/tf_static", "/robot_description") else 3) for t in want):
            assert time.monotonic() < deadline, {k: len(v) for k, v in got.items()}
            op, data = ws.recv()
            if op == 2 and data[0] == 0x01:
                got[subs[struct.unpack_from("<I", data, 1)[0]]].append(data[13:])
        ws.close()
    finally:
        launch.send_signal(signal.SIGINT)
        launch.wait(60)
    tf = codec.decode(got["/tf"][-1], "tf2_msgs/msg/TFMessage")
    assert {"base_link", "wam_link1", "wam_link7"} <= {t.child_frame_id for t in tf.transforms}
    tf_static = codec.decode(got["/tf_static"][0], "tf2_msgs/msg/TFMessage")
    assert "ee_link" in {t.child_frame_id for t in tf_static.transforms}
    state = codec.decode(got["/robot_state"][-1], "mmpc_msgs/msg/RobotState")
    assert len(state.q) == 7 and np.isfinite(state.p_world_ee).all()
    assert "<robot" in codec.decode(got["/robot_description"][0], "std_msgs/msg/String").data
    assert len(codec.decode(got["/predicted_path"][-1], "nav_msgs/msg/Path").poses) > 0
