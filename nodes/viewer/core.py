"""The viewer's pure core: which Foxglove channel a zenoh sample goes to (no zenoh, no server).

A sample is passed through as it is: its CDR payload is the message data of a channel with
message encoding ``cdr`` and the ``ros2msg`` schema of its type (the same schemas the MCAP
logger writes), on the ROS 2 topic of its key (``mmpc/<robot>/tf`` or the ROS 2 wire's
``<domain>/<robot>/tf/<type>/<hash>`` -> ``/tf``), so Foxglove's panels decode it as they
decode a recorded file. Samples whose type is not named or not known are counted, not shown.
The last sample of each latched topic (``/robot_description``, ``/tf_static``, ``/reference``)
is kept, to be sent again to each client that subscribes later (Foxglove's WebSocket protocol
has no latching).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from mmpc.logger import samples as smp
from mmpc.msgs import codec

CDR = "cdr"
ROS2MSG = "ros2msg"


@dataclass(frozen=True)
class ChannelSpec:
    topic: str  # "/tf"
    type_name: str  # "tf2_msgs/msg/TFMessage"
    schema: str  # the ros2msg definition with every dependency
    latched: bool


@dataclass
class Bridge:
    """Maps samples to channel specs, keeps the latched samples, counts what it cannot show."""

    specs: dict[str, ChannelSpec] = field(default_factory=dict)  # topic -> spec
    latched_last: dict[str, bytes] = field(default_factory=dict)  # topic -> last payload
    skipped: dict[str, int] = field(default_factory=dict)  # "<topic> <reason>" -> count
    _kinds: dict[tuple[str, str], tuple[str, str | None]] = field(default_factory=dict)

    def route(self, key: str, encoding: str, payload: bytes) -> tuple[ChannelSpec, bool] | None:
        """``(spec, new)`` for the sample (``new``: its channel must be created first), or None."""
        kind = self._kinds.get((key, encoding))
        if kind is None:
            kind = self._kinds[(key, encoding)] = (smp.ros_topic(key), smp.type_of(key, encoding))
        topic, type_name = kind
        spec = self.specs.get(topic)
        new = spec is None
        if spec is None:
            if type_name is None or not codec.known(type_name):
                self._skip(topic, "no_type" if type_name is None else "unknown_type")
                return None
            row = smp.table_topic(key)
            spec = self.specs[topic] = ChannelSpec(topic, type_name, codec.msgdef(type_name),
                                                   bool(row is not None and row.latched))
        elif type_name != spec.type_name:
            self._skip(topic, "type_mismatch")
            return None
        if spec.latched:
            self.latched_last[topic] = payload
        return spec, new

    def _skip(self, topic: str, reason: str) -> None:
        what = f"{topic} {reason}"
        self.skipped[what] = self.skipped.get(what, 0) + 1
