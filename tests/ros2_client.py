"""A ROS 2 client of a running stack that knows only rmw_zenoh's conventions: no mmpc import.

    python tests/ros2_client.py --connect tcp/127.0.0.1:7447 --domain 0 --msg-dir msgs/msg [--goal-dx 0.05]

What a ROS 2 node on rmw_zenoh does, done by hand with zenoh and rosbags (and the project's
``.msg`` files, as a ROS 2 workspace would build them), so that the tests check the wire,
not mmpc's own functions:

1. ``ros2 node list`` / ``ros2 topic list``: a liveliness ``get`` on ``@ros2_lv/<domain>/**``;
   every token parsed as rmw_zenoh's ``Entity::make(keyexpr)`` does.
2. ``ros2 topic echo /mm0/robot_state``: the data key rebuilt from the publisher's token
   (``<domain>/<topic>/<type>/<hash>``), samples decoded with rosbags; the type hash checked
   against the RIHS01 rosbags computes from the type definition.
3. A late-joining transient-local subscription of ``/mm0/tf_static``: zenoh's
   AdvancedSubscriber with history.
4. ``ros2 topic pub /mm0/reference``: an AdvancedPublisher (transient local, as rmw_zenoh
   declares one), no encoding, rmw_zenoh's attachment, an ``MP`` token; a goal ``(--goal-dx, 0,
   --goal-dz)`` m from the end effector's first received position, in its first orientation; then watches ``/mm0/robot_state`` until
   the end effector is within ``--tolerance-m`` of it.

Prints one JSON object on stdout (the test checks it); exits 0 unless it could not connect.
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import sys
import time
from pathlib import Path

import numpy as np
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore, get_types_from_msg


def parse_token(key: str) -> dict | None:
    """rmw_zenoh's liveliness token: admin/domain/zid/nid/id/kind/enclave/ns/node[/topic/type/hash/qos]."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != "@ros2_lv":
        return None
    demangle = lambda s: s.replace("%", "/")  # noqa: E731
    out = {"domain": int(parts[1]), "zid": parts[2], "nid": parts[3], "id": parts[4], "kind": parts[5],
           "enclave": demangle(parts[6]), "namespace": demangle(parts[7]), "node": demangle(parts[8])}
    if len(parts) >= 13:
        out.update(topic=demangle(parts[9]), dds_type=parts[10], type_hash=parts[11], qos=parts[12])
    return out


def ros_type(dds: str) -> str:
    pkg, kind, _, name = dds.split("::")
    return f"{pkg}/{kind}/{name[:-1]}"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--namespace", default="/mm0")
    ap.add_argument("--msg-dir", required=True)
    ap.add_argument("--goal-dx", type=float, default=0.05, help="goal offset along x from the current ee position, m")
    ap.add_argument("--goal-dz", type=float, default=-0.10, help="goal offset along z, m")
    ap.add_argument("--tolerance-m", type=float, default=2e-3)
    ap.add_argument("--timeout-s", type=float, default=120.0)
    args = ap.parse_args()

    store = get_typestore(Stores.ROS2_JAZZY)
    for path in sorted(Path(args.msg_dir).glob("*.msg")):
        store.register(get_types_from_msg(path.read_text(), f"mmpc_msgs/msg/{path.stem}"))
    conf_json = json.dumps({"mode": "client", "connect": {"endpoints": [args.connect]},
                            "scouting": {"multicast": {"enabled": False}},
                            "timestamping": {"enabled": True}})  # as rmw_zenoh's default session config
    result: dict = {"mmpc_imported": False}
    ns = args.namespace
    for attempt in range(60):  # the router may still be starting
        try:
            session = zenoh.open(zenoh.Config.from_json5(conf_json))
            break
        except zenoh.ZError:
            if attempt == 59:
                raise
            time.sleep(0.5)
    with session:
        zid = str(session.info.zid())
        # 1. the graph (wait until the estimator's and planner's publishers are up)
        deadline = time.monotonic() + args.timeout_s
        tokens: list[dict] = []
        while time.monotonic() < deadline:
            tokens = [t for r in session.liveliness().get(f"@ros2_lv/{args.domain}/**", timeout=2.0)
                      if r.ok is not None and (t := parse_token(str(r.ok.key_expr))) is not None]
            pubs = {t["topic"] for t in tokens if t["kind"] == "MP"}
            if {f"{ns}/robot_state", f"{ns}/tf_static", f"{ns}/cmd", f"{ns}/joint_states"} <= pubs:
                break
            time.sleep(0.5)
        result["raw_tokens"] = sorted({f"{t['kind']} {t.get('topic', '')} {t['node']}" for t in tokens})
        result["nodes"] = sorted({f"{t['namespace'].rstrip('/')}/{t['node']}" for t in tokens if t["kind"] == "NN"})
        result["topics"] = sorted({f"{t['topic']} [{ros_type(t['dds_type'])}]" for t in tokens if t["kind"] in ("MP", "MS")})
        endpoints = {(t["kind"], t["topic"]): t for t in tokens if t["kind"] in ("MP", "MS")}
        result["qos"] = {f"{k} {topic}": t["qos"] for (k, topic), t in endpoints.items()}
        result["hash_ok"] = {topic: t["type_hash"] == store.hash_rihs01(ros_type(t["dds_type"]))
                             for (k, topic), t in endpoints.items()}

        def key_of(topic: str) -> str:
            t = endpoints[("MP", topic)]
            return f"{args.domain}/{topic.strip('/')}/{t['dds_type']}/{t['type_hash']}"

        # 2. echo /<ns>/robot_state
        state_key = key_of(f"{ns}/robot_state")
        result["robot_state_key"] = state_key
        sub = session.declare_subscriber(state_key, zenoh.handlers.RingChannel(64))
        sample = sub.recv()
        msg = store.deserialize_cdr(sample.payload.to_bytes(), "mmpc_msgs/msg/RobotState")
        seq, ts_ns, n, gid = struct.unpack("<qqB16s", sample.attachment.to_bytes())
        result["robot_state"] = {"encoding": str(sample.encoding), "attachment_len": len(sample.attachment.to_bytes()),
                                 "gid_len": n, "p_world_ee": msg.p_world_ee.tolist(), "q": msg.q.tolist()}

        # 3. a late-joining transient-local subscriber of tf_static
        tf_sub = zenoh.ext.declare_advanced_subscriber(
            session, key_of(f"{ns}/tf_static"), zenoh.handlers.FifoChannel(8),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1), subscriber_detection=True)
        tf_sample = tf_sub.recv()
        tf = store.deserialize_cdr(tf_sample.payload.to_bytes(), "tf2_msgs/msg/TFMessage")
        result["tf_static_frames"] = sorted(t.child_frame_id for t in tf.transforms)

        # 4. publish a goal on /<ns>/reference as rmw_zenoh does (reliable + transient local:
        #    cache, publisher detection, sporadic heartbeat), watch the robot reach it
        ref_type = "geometry_msgs/msg/PoseStamped"
        dds, h = "geometry_msgs::msg::dds_::PoseStamped_", store.hash_rihs01(ref_type)
        ref_key = f"{args.domain}/{ns.strip('/')}/reference/{dds}/{h}"
        pub = zenoh.ext.declare_advanced_publisher(
            session, ref_key, cache=zenoh.ext.CacheConfig(1), publisher_detection=True,
            sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=1.0),
            congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE)
        token = session.liveliness().declare_token(
            f"@ros2_lv/{args.domain}/{zid}/0/1/MP/%/%/ros2_client/{(ns + '/reference').replace('/', '%')}/{dds}/{h}/:1:,1:,:,:,,")
        state = msg  # the first state received: the goal is the start pose moved by (dx, 0, dz)
        R = np.asarray(state.theta_world_ee).reshape(3, 3, order="F")  # columns stacked (eq. 4)
        goal = np.asarray(state.p_world_ee) + np.array([args.goal_dx, 0.0, args.goal_dz])
        qw = np.sqrt(max(1e-12, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
        quat = np.array([(R[2, 1] - R[1, 2]) / (4 * qw), (R[0, 2] - R[2, 0]) / (4 * qw), (R[1, 0] - R[0, 1]) / (4 * qw), qw])
        T = store.types
        stamp = state.header.stamp
        pose = T["geometry_msgs/msg/PoseStamped"](
            header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="odom"),
            pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=goal[0], y=goal[1], z=goal[2]),
                                             orientation=T["geometry_msgs/msg/Quaternion"](x=quat[0], y=quat[1], z=quat[2], w=quat[3])))
        time.sleep(0.5)  # let the AdvancedPublisher be discovered (the planner's subscriber is transient local too)
        pub.put(bytes(store.serialize_cdr(pose, ref_type)),
                attachment=struct.pack("<qqB16s", 1, time.time_ns(), 16, os.urandom(16)))
        result["goal"] = goal.tolist()
        best, reached, t0 = float("inf"), False, time.monotonic()
        while time.monotonic() - t0 < args.timeout_s:
            s = sub.try_recv()
            if s is None:
                time.sleep(0.01)
                continue
            st = store.deserialize_cdr(s.payload.to_bytes(), "mmpc_msgs/msg/RobotState")
            err = float(np.linalg.norm(np.asarray(st.p_world_ee) - goal))
            best = min(best, err)
            if err < args.tolerance_m:
                reached = True
                break
        result["goal_error_m"] = best
        result["goal_reached"] = reached
        result["goal_wall_s"] = time.monotonic() - t0
        token.undeclare()
        pub.undeclare()
        tf_sub.undeclare()
        sub.undeclare()
    result["mmpc_imported"] = any(m == "mmpc" or m.startswith("mmpc.") for m in sys.modules)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
