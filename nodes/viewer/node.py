"""The viewer node: the running stack live in Foxglove (its WebSocket protocol, ``foxglove-sdk``).

    mmpc node viewer                                   # ws://127.0.0.1:8765
    mmpc launch launch_configs/default.yaml --set nodes.viewer.enabled=true

Subscribes to every key of the robot (as the logger does, on either wire) and passes each
sample through unchanged to a Foxglove channel (``mmpc.viewer.core``): CDR payloads with
their ``ros2msg`` schemas. Like the logger it fetches the latched samples published before
it started (a ``get``; on the ros2 wire an AdvancedSubscriber with history per latched
topic), and a client that subscribes to a latched topic later gets its last sample at once.
Binds to 127.0.0.1 unless ``host`` says otherwise. Off by default in the
launch files (``nodes.viewer.enabled: false`` in ``common.yaml``).

Diagnostics ``<instance>: view``: clients, channels, forwarded and skipped samples.
"""
from __future__ import annotations

import threading
from typing import TYPE_CHECKING

import zenoh
import zenoh.ext

from mmpc.msgs import topics
from mmpc.runtime import diagnostics as diag
from mmpc.runtime.node import Node
from mmpc.viewer.core import CDR, ROS2MSG, Bridge, ChannelSpec
from mmpc.viewer.params import ViewerParams

if TYPE_CHECKING:
    import foxglove  # imported by setup(): the viewer is optional

_PUT = zenoh.SampleKind.PUT


class _Listener:
    """foxglove's ServerListener: on a subscription to a latched topic, send its last sample."""

    def __init__(self, node: "ViewerNode") -> None:
        self.node = node

    def on_subscribe(self, client, channel) -> None:  # a foxglove server thread: only note it
        with self.node._lock:
            self.node._resend.add(channel.topic)
            self.node.subscriptions += 1

    def on_unsubscribe(self, client, channel) -> None:
        with self.node._lock:
            self.node.subscriptions = max(0, self.node.subscriptions - 1)


class ViewerNode(Node):
    kind = "viewer"
    Params = ViewerParams

    def setup(self) -> None:
        import foxglove

        p: ViewerParams = self.params
        self.bridge = Bridge()
        self._lock = threading.Lock()  # shared with the foxglove listener thread: _resend, subscriptions
        self._channels: dict[str, foxglove.Channel] = {}
        self._resend: set[str] = set()  # latched topics a client just subscribed to
        self.forwarded = 0
        self.subscriptions = 0
        self._fg = foxglove
        self._context = foxglove.Context()
        self.server = foxglove.start_server(name=f"mmpc {self.robot}", host=p.host, port=p.port,
                                            # foxglove calls only the callbacks a listener has; its Protocol lists all
                                            context=self._context, server_listener=_Listener(self),  # type: ignore[arg-type]
                                            supported_encodings=[CDR])
        prefix = self.layout.prefix()
        self._sub = self._session().declare_subscriber(prefix, zenoh.handlers.RingChannel(p.depth))
        self._latched = None  # mmpc wire: the replies of one get
        self._history: list = []  # ros2 wire: one AdvancedSubscriber a latched topic
        if self.layout.is_ros2:
            self._history = [zenoh.ext.declare_advanced_subscriber(
                self._session(), self.layout.key(t), zenoh.handlers.FifoChannel(16),
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1), subscriber_detection=True)
                for t in topics.TOPICS.values() if t.latched]
        else:
            self._latched = self._session().get(prefix, zenoh.handlers.FifoChannel(64), timeout=5.0)
        self.every(self.ctx.diagnostics_period_s, self._report, wall=True)

    def on_start(self) -> None:
        self.log(f"viewer: Foxglove WebSocket on ws://{self.params.host}:{self.server.port}")
        self.emit_event("viewer", f"ws://{self.params.host}:{self.server.port}")

    def spin_once(self) -> bool:
        n = 0
        while n < self.params.batch and (sample := self._sub.try_recv()) is not None:
            n += 1
            self._forward(sample)
        for sub in self._history:
            while (sample := sub.try_recv()) is not None:
                self._forward(sample)
        if self._latched is not None:
            try:
                while (reply := self._latched.try_recv()) is not None:
                    if reply.ok is not None:
                        self._forward(reply.ok)
            except Exception:  # the query is over
                self._latched = None
        if self._resend:
            with self._lock:
                topics_, self._resend = self._resend, set()
            for topic in topics_:  # to every client: a repeat of a latched sample is harmless
                payload = self.bridge.latched_last.get(topic)
                if payload is not None and topic in self._channels:
                    self._channels[topic].log(payload)
        return super().spin_once() or n > 0

    def _forward(self, sample: zenoh.Sample) -> None:
        if sample.kind != _PUT:
            return
        payload = sample.payload.to_bytes()
        routed = self.bridge.route(str(sample.key_expr), str(sample.encoding), payload)
        if routed is None:
            return
        spec, new = routed
        channel = self._channels[spec.topic] if not new else self._open(spec)
        channel.log(payload)
        self.forwarded += 1

    def _open(self, spec: ChannelSpec) -> foxglove.Channel:
        schema = self._fg.Schema(name=spec.type_name, encoding=ROS2MSG, data=spec.schema.encode())
        channel = self._fg.Channel(spec.topic, schema=schema, message_encoding=CDR, context=self._context)
        with self._lock:
            self._channels[spec.topic] = channel
        return channel

    def _report(self, now_ns: int) -> None:
        values = {"url": f"ws://{self.params.host}:{self.server.port}", "channels": len(self._channels),
                  "subscriptions": self.subscriptions, "forwarded": self.forwarded}
        values.update({f"skipped {k}": v for k, v in sorted(self.bridge.skipped.items())})
        self.report("view", diag.OK, f"{len(self._channels)} channels, {self.forwarded} samples forwarded", values)

    def on_stop(self) -> None:
        for sub in self._history:
            sub.undeclare()
        self._sub.undeclare()
        self.server.stop()
