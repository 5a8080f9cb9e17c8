"""How a zenoh sample maps onto MCAP records, both ways (the one place that knows it).

A sample is (key, encoding, attachment, payload). The rmw_zenoh-style attachment carries
(sequence int64, source timestamp int64 ns, publisher gid 16 bytes); see ``mmpc.msgs.codec``.

Recording (``mmpc.logger.recorder``):

- one MCAP **channel** per (key, encoding, publisher gid, sequence high word); its topic is
  the ROS 2 topic of the key (``mmpc/<robot>/joint_states`` -> ``/joint_states``), its
  message encoding ``cdr``, its schema the ``ros2msg`` definition of the type named by the
  encoding; its metadata ``{zenoh_key, zenoh_encoding, gid, sequence_high, attachment}``;
- one MCAP **message** per sample: ``data`` = the payload as received, ``log_time`` = arrival
  (ns, made strictly increasing), ``publish_time`` = the attachment's source timestamp,
  ``sequence`` = the low 32 bits of the attachment's sequence number.

MCAP's ``sequence`` is uint32 while the attachment's is int64: the high 32 bits go into the
channel's ``sequence_high`` (a publisher that passes 2**32 samples gets a second channel),
so the sequence is restored exactly: ``(sequence_high << 32) | sequence``.
``attachment`` is ``rmw_zenoh`` (rebuilt exactly from the three fields), ``none`` (the
sample had none: replayed without) or ``foreign`` (an attachment of another format: its
bytes are not kept, it is replayed without one, and the recorder counts such samples).

Replaying (``mmpc.tools.replay``) inverts this with ``read_samples``.
"""
from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import dataclass
from os import PathLike

from mcap.reader import make_reader

from mmpc.errors import MessageError
from mmpc.msgs import codec, topics

#: The MCAP header's library of files the recorder writes: their log times strictly increase
#: in file order (so they are read in file order, without the reader's time-ordering heap).
LIBRARY_NAME = "mmpc-logger"

META_KEY = "zenoh_key"
META_ENCODING = "zenoh_encoding"
META_GID = "gid"  # 32 hex digits, "" when the sample had no attachment
META_SEQ_HIGH = "sequence_high"  # decimal, the attachment sequence's bits 32..63 (signed)
META_ATTACHMENT = "attachment"  # "rmw_zenoh" | "none" | "foreign"
ATT_RMW, ATT_NONE, ATT_FOREIGN = "rmw_zenoh", "none", "foreign"


def ros_topic(key: str) -> str:
    """ROS 2 topic of a zenoh key: ``mmpc/<robot>/<name>`` -> ``/<name>`` (other keys: ``/<key>``)."""
    try:
        return "/" + topics.split_key(key)[1]
    except ValueError:
        return "/" + key.strip("/")


def split_sequence(seq: int) -> tuple[int, int]:
    """int64 sequence -> (high word for the channel, low 32 bits for Message.sequence)."""
    return seq >> 32, seq & 0xFFFF_FFFF


def join_sequence(high: int, low: int) -> int:
    return (high << 32) | low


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
class ChannelMapping:
    """What a channel's metadata says about its samples (parsed once per channel)."""

    topic: str
    key: str
    encoding: str
    type_name: str
    gid: bytes | None  # None: replayed without attachment
    sequence_high: int

    @classmethod
    def of(cls, topic: str, metadata: dict[str, str], schema_name: str) -> "ChannelMapping":
        try:
            key, encoding, mode = metadata[META_KEY], metadata[META_ENCODING], metadata[META_ATTACHMENT]
            gid = bytes.fromhex(metadata[META_GID]) if mode == ATT_RMW else None
            high = int(metadata.get(META_SEQ_HIGH, "0"))
        except KeyError as exc:
            raise MessageError(f"channel {topic}: metadata has no {exc.args[0]!r}; not written by the mmpc logger") from None
        except ValueError as exc:
            raise MessageError(f"channel {topic}: bad mmpc channel metadata ({exc})") from None
        return cls(topic, key, encoding, schema_name, gid, high)

    def sample(self, log_time_ns: int, publish_time_ns: int, sequence: int, data: bytes) -> RecordedSample:
        """The recorded sample of one MCAP message of this channel (inverse of the recorder)."""
        attachment = None
        if self.gid is not None:
            seq = join_sequence(self.sequence_high, sequence)
            attachment = codec.Attachment(seq, publish_time_ns, self.gid).to_bytes()
        return RecordedSample(self.key, self.encoding, attachment, bytes(data), log_time_ns, publish_time_ns,
                              self.topic, self.type_name)


def read_samples(path: str | PathLike, topics: Collection[str] | None = None) -> Iterator[RecordedSample]:
    """The file's samples in log-time order; ``topics``: ROS 2 topics or zenoh keys to keep."""
    wanted = set(topics) if topics else None
    channels: dict[int, ChannelMapping | None] = {}  # None: filtered out
    with open(path, "rb") as f:
        reader = make_reader(f)
        ours = reader.get_header().library.startswith(LIBRARY_NAME + "/")
        for schema, channel, message in reader.iter_messages(log_time_order=not ours):
            mapping = channels.get(channel.id, False)
            if mapping is False:
                keep = wanted is None or channel.topic in wanted or channel.metadata.get(META_KEY) in wanted
                mapping = channels[channel.id] = ChannelMapping.of(
                    channel.topic, dict(channel.metadata), schema.name if schema else "") if keep else None
            if mapping is not None:
                yield mapping.sample(message.log_time, message.publish_time, message.sequence, message.data)
