"""Publications and subscriptions on one zenoh session: the only code that puts and receives.

:class:`Outbox` encodes a message, fills the rmw_zenoh attachment (sequence number, wall
timestamp, 16-byte gid) and puts it with the topic's encoding and QoS. :class:`Inbox` holds
a subscription whose samples wait in a zenoh channel (FIFO or ring) until the owner pulls
them with :meth:`Inbox.try_recv` in its own loop; every sample is checked by a
:class:`~mmpc.runtime.inputs.TopicChecker` (counted and dropped when bad).

Two key layouts (``mmpc.msgs.layout``): ``mmpc`` (``mmpc/<robot>/<name>``, the type in the
encoding, latched topics answered by a queryable) and ``ros2`` (rmw_zenoh's keys, no
encoding, latched topics through zenoh's AdvancedPublisher with a cache of one sample and
an AdvancedSubscriber that asks late-joining publishers for it, as rmw_zenoh does for
transient-local durability). The liveliness tokens of the ROS 2 graph are the node's
(``mmpc.runtime.node``).

Waking up: an Inbox given a ``wake`` event also declares a second subscriber on its key whose
callback only sets that ``threading.Event`` (it never calls zenoh, as zenoh requires, and
never touches the data), so the owner's loop can sleep on the event instead of polling.
"""
from __future__ import annotations

import os
import threading
import time
from typing import Any, Callable, Literal

import zenoh
import zenoh.ext

from mmpc.errors import MessageError
from mmpc.msgs import codec
from mmpc.msgs.layout import Layout
from mmpc.msgs.topics import Topic, topic as lookup_topic
from mmpc.runtime.inputs import Received, Rejection, TopicChecker

_PRIORITY = {
    "real_time": zenoh.Priority.REAL_TIME, "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "data_high": zenoh.Priority.DATA_HIGH, "data": zenoh.Priority.DATA, "data_low": zenoh.Priority.DATA_LOW,
}
_CONGESTION = {"block": zenoh.CongestionControl.BLOCK, "drop": zenoh.CongestionControl.DROP}

Overflow = Literal["drop_oldest", "block"]

#: How long ``Outbox.put(..., hand_off=True)`` sleeps after the put, s: it lets this process's
#: zenoh I/O threads send the sample before the caller goes on with its own work. A node that
#: keeps the CPU right after ``put()`` holds its sample back about as long (the I/O thread it
#: woke waits for that CPU; a shorter GIL switch interval or ``sched_yield`` do not help).
#: ``mmpc bench --transport``, raw zenoh echo through the router with 2 ms of Python work
#: after its put, pings 20 ms apart: round trip 3.1-3.7 ms median without a hand-off, 1.0-1.45 ms
#: with a 0.5 ms sleep (p90 1.1-3.4 ms: some runs still lose the race), 1.2-1.3 ms with no work
#: at all; 0.1 ms and 0.3 ms sleeps gave 1.24-1.35 ms medians with p90 always above 3 ms.
#: For the control path: the plant's joint states, the estimator's snapshot, the command.
HAND_OFF_S = 5e-4

#: Heartbeat period of a transient-local AdvancedPublisher (sporadic: only after a change),
#: s; a subscriber that missed the last sample asks the cache for it (rmw_zenoh: the same
#: ``sample_miss_detection`` with ``HeartbeatSporadic`` for reliable transient-local).
LATCHED_HEARTBEAT_S = 1.0


def as_topic(t: str | Topic) -> Topic:
    return t if isinstance(t, Topic) else lookup_topic(t)


class Outbox:
    """A publisher of one topic of the table (type, encoding and QoS from the table)."""

    def __init__(self, session: zenoh.Session, topic: str | Topic, robot: str, layout: Layout | None = None) -> None:
        self.topic = as_topic(topic)
        self.layout = layout or Layout("mmpc", robot)
        self.key = self.layout.key(self.topic)
        self.encoding = self.layout.encoding(self.topic)  # None on the ros2 wire
        self.gid = os.urandom(codec.GID_SIZE)
        self.sequence_number = 0  # of the last sample put
        self.last: tuple[bytes, bytes | None] | None = None  # (payload, attachment) of the last sample
        qos: dict[str, Any] = dict(congestion_control=_CONGESTION[self.topic.congestion], priority=_PRIORITY[self.topic.priority],
                   express=self.topic.express, reliability=zenoh.Reliability.RELIABLE)
        if self.encoding is not None:
            qos["encoding"] = zenoh.Encoding(self.encoding)
        self._queryable = None
        self._pub: zenoh.Publisher | zenoh.ext.AdvancedPublisher
        if self.topic.latched and self.layout.is_ros2:  # transient local: the cache answers late joiners
            self._pub = zenoh.ext.declare_advanced_publisher(
                session, self.key, cache=zenoh.ext.CacheConfig(1), publisher_detection=True,
                sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=LATCHED_HEARTBEAT_S),
                **qos)
        else:
            self._pub = session.declare_publisher(self.key, **qos)
            if self.topic.latched:
                self._queryable = session.declare_queryable(self.key, zenoh.handlers.FifoChannel(64), complete=True)

    def put(self, msg: Any, *, hand_off: bool = False) -> codec.Attachment:
        """Encode and publish ``msg`` (its type must be the topic's); returns the attachment sent.

        ``hand_off``: then sleep :data:`HAND_OFF_S`, so that the sample leaves before the
        caller's next piece of work (for samples on the control path).
        """
        if getattr(msg, "__msgtype__", None) != self.topic.type:
            raise MessageError(f"topic '{self.topic.name}' carries {self.topic.type}, "
                               f"not {getattr(msg, '__msgtype__', type(msg).__name__)}")
        att = self.put_payload(codec.encode(msg))
        if hand_off:
            time.sleep(HAND_OFF_S)
        return att

    def put_payload(self, payload: bytes, *, sequence_number: int | None = None) -> codec.Attachment:
        """Publish already-encoded CDR bytes with a fresh attachment.

        ``sequence_number`` skips ahead (tests of loss detection); it must not go backwards.
        """
        seq = self.sequence_number + 1 if sequence_number is None else int(sequence_number)
        if seq <= self.sequence_number:
            raise ValueError(f"sequence number {seq} <= last {self.sequence_number}")
        self.sequence_number = seq
        att = codec.Attachment(seq, time.time_ns(), self.gid)
        raw = att.to_bytes()
        self._pub.put(payload, attachment=raw)
        if self._queryable is not None:
            self.last = (payload, raw)
        return att

    def put_raw(self, payload: bytes, *, encoding: str | None = None, attachment: bytes | None = None) -> None:
        """Publish arbitrary bytes, encoding and attachment on this key (tests of bad input, replay)."""
        self._pub.put(payload, encoding=zenoh.Encoding(encoding) if encoding else None, attachment=attachment)

    def serve_queries(self) -> int:
        """Answer pending ``get``s of a latched topic with the last sample; returns how many."""
        if self._queryable is None:
            return 0
        n = 0
        while (query := self._queryable.try_recv()) is not None:
            with query:
                if self.last is not None:
                    query.reply(self.key, self.last[0], encoding=zenoh.Encoding(self.encoding) if self.encoding else None,
                                attachment=self.last[1])
            n += 1
        return n

    def undeclare(self) -> None:
        for entity in (self._queryable, self._pub):
            if entity is not None:
                try:
                    entity.undeclare()
                except Exception:
                    pass


class Inbox:
    """A subscription to one topic of the table, pulled by its owner.

    ``depth``: samples held in the zenoh channel. ``overflow``: ``drop_oldest`` (a ring: the
    network never waits for this node; dropped samples show as loss) or ``block`` (a FIFO:
    back-pressure to the publisher, nothing lost; the owner must keep up).
    """

    def __init__(self, session: zenoh.Session, topic: str | Topic, robot: str, *, depth: int = 16,
                 overflow: Overflow = "drop_oldest", check_stamps: bool = True,
                 on_reject: Callable[[Rejection], None] | None = None,
                 wake: threading.Event | None = None, max_future_s: float | None = None,
                 now_ns: Callable[[], int | None] | None = None, layout: Layout | None = None) -> None:
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        if overflow not in ("drop_oldest", "block"):
            raise ValueError(f"overflow must be 'drop_oldest' or 'block', got {overflow!r}")
        self.topic = as_topic(topic)
        self.layout = layout or Layout("mmpc", robot)
        self.key = self.layout.key(self.topic)
        self.depth, self.overflow = depth, overflow
        self.checker = TopicChecker(self.topic.name, self.topic.type, check_stamps=check_stamps,
                                    max_future_s=max_future_s, now_ns=now_ns, typed_key=self.layout.is_ros2)
        self.on_reject = on_reject
        channel: zenoh.handlers.FifoChannel[zenoh.Sample] | zenoh.handlers.RingChannel[zenoh.Sample] = (
            zenoh.handlers.FifoChannel(depth) if overflow == "block" else zenoh.handlers.RingChannel(depth))
        self._replies = None
        self._replies_until = 0.0
        self._sub: zenoh.Subscriber | zenoh.ext.AdvancedSubscriber
        if self.topic.latched and self.layout.is_ros2:  # transient local: history from each publisher's cache
            self._sub = zenoh.ext.declare_advanced_subscriber(
                session, self.key, channel, subscriber_detection=True,
                history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
                recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True))
        else:
            self._sub = session.declare_subscriber(self.key, channel)
        self.wake = wake
        self._bell = None
        if wake is not None:  # declared after the channel: zenoh delivers to it first
            def ring(_sample: zenoh.Sample) -> None:
                wake.set()
            self._bell = session.declare_subscriber(self.key, zenoh.handlers.Callback(ring))
        if self.topic.latched and not self.layout.is_ros2:  # ask the publisher for its last sample
            self._replies = session.get(self.key, zenoh.handlers.FifoChannel(16), timeout=5.0)
            self._replies_until = time.monotonic() + 6.0

    def _next_sample(self):
        if self._replies is not None:
            try:
                reply = self._replies.try_recv()
            except Exception:  # the query is over
                reply, self._replies = None, None
            if reply is not None:
                if reply.ok is not None:
                    return reply.ok
            elif time.monotonic() > self._replies_until:
                self._replies = None
        return self._sub.try_recv()

    def try_recv(self) -> Received | None:
        """The next accepted sample, or None when none is waiting (bad ones are counted and skipped)."""
        while (sample := self._next_sample()) is not None:
            result = self.checker.check(sample.payload.to_bytes(), str(sample.encoding),
                                        None if sample.attachment is None else sample.attachment.to_bytes(),
                                        str(sample.key_expr), is_put=sample.kind == zenoh.SampleKind.PUT)
            if isinstance(result, Received):
                return result
            if self.on_reject is not None:
                self.on_reject(result)
        return None

    def drain(self, max_n: int | None = None) -> list[Received]:
        """Every accepted sample waiting (at most ``max_n``), oldest first."""
        out: list[Received] = []
        while max_n is None or len(out) < max_n:
            rx = self.try_recv()
            if rx is None:
                break
            out.append(rx)
        return out

    def latest(self) -> Received | None:
        """Drain and return only the newest accepted sample (None if none waiting)."""
        last = None
        while (rx := self.try_recv()) is not None:
            last = rx
        return last

    def recv(self, timeout_s: float, *, poll_s: float = 0.005,
             idle: Callable[[], bool] | None = None) -> Received | None:
        """Wait up to ``timeout_s`` (wall time) for the next accepted sample.

        Sleeps on the ``wake`` event if the inbox has one (at most ``poll_s`` at a time), else
        polls every ``poll_s``. ``idle()`` is called between waits; when it returns True (e.g.
        the node is stopping) the wait ends with None.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            rx = self.try_recv()
            if rx is not None:
                return rx
            if idle is not None and idle():
                return None
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            if self.wake is not None:
                self.wake.wait(min(poll_s, left))
                self.wake.clear()
            else:
                time.sleep(min(poll_s, left))

    def undeclare(self) -> None:
        for entity in (self._bell, self._sub):
            if entity is not None:
                try:
                    entity.undeclare()
                except Exception:
                    pass
