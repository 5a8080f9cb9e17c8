"""Outbox and Inbox on a real router, in this process: latched topics, type checks, overflow."""
import time

import pytest

from mmpc.errors import MessageError
from mmpc.msgs import codec
from mmpc.runtime.testing import TestSession
from mmpc.runtime.wire import Inbox


def _reference(x):
    return codec.new("geometry_msgs/msg/PoseStamped", header=codec.header(time.time_ns(), "odom"),
                     pose=codec.new("geometry_msgs/msg/Pose", position=codec.new("geometry_msgs/msg/Point", x=x)))


def test_a_latched_topic_reaches_a_late_subscriber(zenoh_router, robot_name):
    with TestSession(zenoh_router.endpoint, robot_name) as pub, TestSession(zenoh_router.endpoint, robot_name) as sub:
        out = pub.outbox("reference")
        out.put(_reference(1.0))
        out.put(_reference(2.0))
        time.sleep(0.2)
        late = Inbox(sub.session, "reference", robot_name)  # subscribes, then asks for the last sample
        deadline = time.monotonic() + 5
        rx = None
        while rx is None and time.monotonic() < deadline:
            out.serve_queries()  # what the publishing node's loop does
            rx = late.try_recv()
            time.sleep(0.01)
        assert rx is not None and rx.msg.pose.position.x == 2.0 and rx.sequence_number == 2
        out.put(_reference(3.0))
        rx = late.recv(5.0)
        assert rx.msg.pose.position.x == 3.0 and rx.sequence_number == 3


def test_put_refuses_the_wrong_type(zenoh_router, robot_name):
    with TestSession(zenoh_router.endpoint, robot_name) as s:
        with pytest.raises(MessageError, match="topic 'cmd' carries mmpc_msgs/msg/Command, not std_msgs/msg/String"):
            s.publish("cmd", codec.new("std_msgs/msg/String"))


def test_a_ring_keeps_the_newest_and_the_gap_shows_as_loss(zenoh_router, robot_name):
    def ping(i):
        return codec.new("mmpc_msgs/msg/Command", header=codec.header(i), joint_velocities=[float(i)] + [0.0] * 6)

    with TestSession(zenoh_router.endpoint, robot_name) as pub, TestSession(zenoh_router.endpoint, robot_name) as sub:
        ring = Inbox(sub.session, "bench/ping", robot_name, depth=5, overflow="drop_oldest")
        time.sleep(0.2)
        pub.publish("bench/ping", ping(0))
        assert int(ring.recv(5.0).msg.joint_velocities[0]) == 0  # sequence number 1 seen
        for i in range(1, 51):  # the receiver does not pull meanwhile: the ring overflows
            pub.publish("bench/ping", ping(i))
        time.sleep(0.5)
        got = [int(rx.msg.joint_velocities[0]) for rx in ring.drain()]
        assert got == [46, 47, 48, 49, 50]
        assert ring.checker.loss.lost == 45  # sequence numbers 2..46 never pulled


def test_a_handler_that_raises_is_reported_and_the_node_goes_on(zenoh_router, robot_name):
    import threading

    from mmpc.runtime.node import Node, NodeContext
    from mmpc.runtime.session import ZenohParams

    class Fragile(Node):
        def setup(self):
            self.pong = self.publish("bench/pong")
            self.subscribe("bench/ping", on_message=self.on_ping)

        def on_ping(self, rx):
            if rx.msg.joint_velocities[0] < 0:
                raise ValueError("negative index")
            self.pong.put(rx.msg)

    ctx = NodeContext(instance="fragile", robot=robot_name, zenoh=ZenohParams(connect=[zenoh_router.endpoint]))
    node = Fragile(None, ctx)
    thread = threading.Thread(target=node.run)
    with TestSession(zenoh_router.endpoint, robot_name) as s:
        s.subscribe("bench/pong")
        s.subscribe("diagnostics")
        thread.start()
        s.wait_for_node("fragile")
        s.publish("bench/ping", codec.new("mmpc_msgs/msg/Command", header=codec.header(1), joint_velocities=[-1.0] + [0.0] * 6))
        st = s.wait_for_diagnostics(lambda st: st.name == "fragile: handlers")
        assert st.level == st.ERROR and "on_ping raised ValueError: negative index" in st.message
        s.publish("bench/ping", codec.new("mmpc_msgs/msg/Command", header=codec.header(2), joint_velocities=[5.0] + [0.0] * 6))
        assert s.wait_for("bench/pong").msg.joint_velocities[0] == 5.0
        node.request_stop()
        thread.join(5)
        assert not thread.is_alive()


def test_a_lockstep_node_runs_its_timers_on_the_clock_topic(zenoh_router, robot_name):
    import threading

    from mmpc.runtime.node import Node, NodeContext
    from mmpc.runtime.session import ZenohParams

    class Ticker(Node):
        def setup(self):
            self.every(0.1, lambda now: self.emit_event("tick", str(now)))  # 0.1 s of simulation time

    ctx = NodeContext(instance="ticker", robot=robot_name, timing="lockstep",
                      zenoh=ZenohParams(connect=[zenoh_router.endpoint]))
    node = Ticker(None, ctx)
    thread = threading.Thread(target=node.run)
    with TestSession(zenoh_router.endpoint, robot_name) as s:
        s.subscribe("events")
        thread.start()
        s.wait_for_node("ticker")
        ticks = []
        for t_ms in (1000, 1050, 1100, 1350, 1400, 1450):
            s.publish("clock", codec.new("rosgraph_msgs/msg/Clock", clock=codec.ns_to_time(t_ms * 1_000_000)))
            deadline = time.monotonic() + 5
            while node.now_ns() != t_ms * 1_000_000 and time.monotonic() < deadline:  # one clock step at a time
                time.sleep(0.005)
            if t_ms in (1100, 1350, 1400):  # due: first at start + period, then each period; missed ones skipped
                ticks.append(int(s.wait_for_event("tick").msg.data.split()[1]))
        time.sleep(0.3)
        assert s.subscribe("events").try_recv() is None  # 1.45 s is not due (next: 1.5 s)
        assert ticks == [1_100_000_000, 1_350_000_000, 1_400_000_000]
        assert node.now_ns() == 1_450_000_000
        node.request_stop()
        thread.join(5)
