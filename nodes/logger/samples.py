"""How a zenoh sample maps onto MCAP records, both ways (the one place that knows it).

A sample is (key, encoding, attachment, payload). The rmw_zenoh-style attachment carries
(sequence int64, source timestamp int64 ns, publisher gid 16 bytes); see ``mmpc.msgs.codec``.

Recording (``mmpc.logger.recorder``), as rosbag2's MCAP storage plugin writes a bag:

- one MCAP **channel** per ROS 2 topic: the topic of the key (``mmpc/<robot>/joint_states``
  and the ROS 2 wire's ``<domain>/<robot>/joint_states/<type>/<hash>`` both ->
  ``/joint_states``), message encoding ``cdr``, the ``ros2msg`` schema of its type (named by
  the encoding ``application/cdr;<type>`` or, on the ROS 2 wire, by the key), metadata
  ``offered_qos_profiles`` (rosbag2's YAML), ``topic_type_hash`` (RIHS01) and ``zenoh_key``;
- a sample whose type cannot be named, is unknown, or differs from its topic's channel is
  **not** written (a channel without a schema is a file ``ros2 bag info`` refuses): it is
  counted by reason (``McapRecorder.stray``);
- one **stream** per (key, encoding, publisher gid, attachment kind, sequence bits 20..63) of a
  channel, numbered 0..4095 in the channel and described once by a ``mmpc.stream`` metadata
  record ``{topic, index, zenoh_key, zenoh_encoding, gid, sequence_high, attachment}``,
  written before its first message;
- one MCAP **message** per sample: ``data`` = the payload as received, ``log_time`` = arrival
  (ns, made strictly increasing), ``publish_time`` = the attachment's source timestamp,
  ``sequence`` = ``stream index << 20 | the attachment sequence's low 20 bits`` (rosbag2
  writes 0 there and reads nothing from it).

So the attachment is restored exactly: ``sequence_high << 20 | (sequence & 0xFFFFF)``, the
gid and the encoding from the stream. ``attachment`` is ``rmw_zenoh`` (rebuilt exactly from
the three fields), ``none`` (the sample had none: replayed without) or ``foreign`` (an
attachment of another format: its bytes are not kept, it is replayed without one, and the
recorder counts such samples).

Replaying (``mmpc.tools.replay``) inverts this with ``read_samples`` (which also reads the
files of earlier versions: one channel per key and publisher, the stream in its metadata).
"""
from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import dataclass
from os import PathLike

from mcap.reader import make_reader

from mmpc.errors import MessageError
from mmpc.msgs import codec, ros2, topics

#: The MCAP header's library of files the recorder writes: their log times strictly increase
#: in file order (so they are read in file order, without the reader's time-ordering heap).
LIBRARY_NAME = "mmpc-logger"

META_STREAM = "mmpc.stream"  # metadata record describing one stream of a channel
META_KEY = "zenoh_key"
META_ENCODING = "zenoh_encoding"
META_GID = "gid"  # 32 hex digits, "" when the sample had no attachment
META_SEQ_HIGH = "sequence_high"  # decimal, the attachment sequence's bits 20..63 (signed)
META_ATTACHMENT = "attachment"  # "rmw_zenoh" | "none" | "foreign"
META_QOS = "offered_qos_profiles"  # channel metadata, rosbag2's YAML
META_TYPE_HASH = "topic_type_hash"  # channel metadata, RIHS01_<sha256>
ATT_RMW, ATT_NONE, ATT_FOREIGN = "rmw_zenoh", "none", "foreign"

#: MCAP ``sequence`` = stream index (high bits) | low bits of the attachment's sequence.
SEQUENCE_LOW_BITS = 20
MAX_STREAMS = 1 << (32 - SEQUENCE_LOW_BITS)  # per channel
_LOW_MASK = (1 << SEQUENCE_LOW_BITS) - 1

# Files of earlier mmpc loggers (one channel per key and publisher): bits 32..63 in the channel.
_LEGACY_LOW_BITS = 32


def ros_topic(key: str, namespaced: bool = False) -> str:
    """ROS 2 topic of a zenoh key: ``mmpc/<robot>/<name>`` and the ROS 2 wire's
    ``<domain>/<robot>/<name>/<type>/<hash>`` -> ``/<name>``, or ``/<robot>/<name>`` when
    ``namespaced`` (a file of several robots; the robot is the ROS 2 namespace); other keys: ``/<key>``."""
    parsed = ros2.parse_key(key)
    if parsed is not None:
        return "/" + parsed.name
    try:
        robot, name = topics.split_key(key)
    except ValueError:
        return "/" + key.strip("/")
    return f"/{robot}/{name}" if namespaced else "/" + name


def type_of(key: str, encoding: str) -> str | None:
    """The ROS 2 type of a sample: the encoding's (``application/cdr;T``), else the ROS 2
    wire key's; None when neither names one. A ROS 2 key and an encoding that disagree: None."""
    from_encoding = codec.typename_of(encoding)
    parsed = ros2.parse_key(key)
    if parsed is None:
        return from_encoding
    if from_encoding is not None and from_encoding != parsed.type:
        return None
    return parsed.type


def table_topic(key: str) -> topics.Topic | None:
    """The table's row of a key of either wire (None for a key outside the table)."""
    parsed = ros2.parse_key(key)
    name = parsed.name if parsed is not None else None
    if name is None:
        try:
            name = topics.split_key(key)[1]
        except ValueError:
            return None
    return topics.TOPICS.get(name)


def split_sequence(seq: int) -> tuple[int, int]:
    """int64 sequence -> (high part for the stream, low 20 bits for Message.sequence)."""
    return seq >> SEQUENCE_LOW_BITS, seq & _LOW_MASK


def join_sequence(high: int, low: int, low_bits: int = SEQUENCE_LOW_BITS) -> int:
    return (high << low_bits) | low


@dataclass(slots=True)
class RecordedSample:
    """A zenoh sample as recorded: enough to publish it again byte for byte."""

    key: str
    encoding: str
    attachment: bytes | None
    payload: bytes
    log_time_ns: int  # arrival at the logger
    publish_time_ns: int  # the sender's timestamp (the attachment's), else log time
    topic: str  # the ROS 2 topic name
    type_name: str  # e.g. "sensor_msgs/msg/JointState" ("" if the encoding names none)


@dataclass(frozen=True, slots=True)
class StreamMapping:
    """What a stream's record (or an old file's channel metadata) says about its samples."""

    topic: str
    key: str
    encoding: str
    type_name: str
    gid: bytes | None  # None: replayed without attachment
    sequence_high: int
    low_bits: int = SEQUENCE_LOW_BITS

    @classmethod
    def of(cls, topic: str, metadata: dict[str, str], schema_name: str,
           low_bits: int = SEQUENCE_LOW_BITS) -> "StreamMapping":
        try:
            key, encoding, mode = metadata[META_KEY], metadata[META_ENCODING], metadata[META_ATTACHMENT]
            gid = bytes.fromhex(metadata[META_GID]) if mode == ATT_RMW else None
            high = int(metadata.get(META_SEQ_HIGH, "0"))
        except KeyError as exc:
            raise MessageError(f"channel {topic}: stream has no {exc.args[0]!r}; not written by the mmpc logger") from None
        except ValueError as exc:
            raise MessageError(f"channel {topic}: bad mmpc stream metadata ({exc})") from None
        return cls(topic, key, encoding, schema_name, gid, high, low_bits)

    def sample(self, log_time_ns: int, publish_time_ns: int, low: int, data: bytes) -> RecordedSample:
        """The recorded sample of one MCAP message of this stream (inverse of the recorder)."""
        attachment = None
        if self.gid is not None:
            seq = join_sequence(self.sequence_high, low, self.low_bits)
            attachment = codec.Attachment(seq, publish_time_ns, self.gid).to_bytes()
        return RecordedSample(self.key, self.encoding, attachment, bytes(data), log_time_ns, publish_time_ns,
                              self.topic, self.type_name)


#: The name earlier code used.
ChannelMapping = StreamMapping


def read_samples(path: str | PathLike, topics: Collection[str] | None = None) -> Iterator[RecordedSample]:
    """The file's samples in log-time order; ``topics``: ROS 2 topics or zenoh keys to keep."""
    wanted = set(topics) if topics else None
    with open(path, "rb") as f:
        reader = make_reader(f)
        ours = reader.get_header().library.startswith(LIBRARY_NAME + "/")
        streams: dict[tuple[str, int], dict[str, str]] = {}
        for m in reader.iter_metadata():
            if m.name == META_STREAM:
                md = dict(m.metadata)
                try:
                    streams[(md["topic"], int(md["index"]))] = md
                except (KeyError, ValueError):
                    raise MessageError(f"{path}: bad {META_STREAM} record {md}") from None
        cache: dict[tuple[int, int], StreamMapping | None] = {}  # (channel, index) -> mapping; None: filtered
        for schema, channel, message in reader.iter_messages(log_time_order=not ours):
            legacy = META_GID in channel.metadata  # one channel per stream, described by itself
            index = 0 if legacy else message.sequence >> SEQUENCE_LOW_BITS
            key = (channel.id, index)
            if key not in cache:
                if legacy:
                    md, low_bits = dict(channel.metadata), _LEGACY_LOW_BITS
                else:
                    found, low_bits = streams.get((channel.topic, index)), SEQUENCE_LOW_BITS
                    if found is None:
                        raise MessageError(f"{path}: channel {channel.topic}: no {META_STREAM} record for stream {index}")
                    md = found
                keep = wanted is None or channel.topic in wanted or md.get(META_KEY) in wanted
                cache[key] = StreamMapping.of(channel.topic, md, schema.name if schema else "", low_bits) if keep else None
            mapping = cache[key]
            if mapping is not None:
                low = message.sequence if mapping.low_bits == _LEGACY_LOW_BITS else message.sequence & _LOW_MASK
                yield mapping.sample(message.log_time, message.publish_time, low, message.data)
