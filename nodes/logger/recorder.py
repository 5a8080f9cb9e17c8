"""The logger's pure core: write zenoh samples into a ROS 2 MCAP file (no zenoh here).

``McapRecorder.record(key, encoding, attachment, payload, log_time_ns)`` writes one sample
as received (no decode, no re-encode), mapped as ``mmpc.logger.samples`` describes; the
file is what rosbag2's MCAP storage plugin (``rosbag2_storage_mcap/src/mcap_storage.cpp``)
writes and reads: profile ``ros2``, one channel per topic, message encoding ``cdr``, a
``ros2msg`` schema on every channel with every dependency (``mmpc.msgs.codec.msgdef``:
rosbags' ``generate_msgdef(type, ros_version=2)``, the ``MSG: pkg/Type`` sections rosbag2
writes), channel metadata ``offered_qos_profiles`` (rosbag2's YAML: ``transient_local`` for
the latched topics) and ``topic_type_hash`` (RIHS01), and at close a ``rosbag2`` metadata
record (``serialized_metadata``: the bag's metadata YAML, version 9), zstd chunks. It opens
in Foxglove, ``rosbags`` and ``mcap`` + ``mcap_ros2`` readers. A sample that would need a
channel without a schema (no type named, unknown type, another type than its topic's) is not
written but counted (``stray``, reported on diagnostics and in ``mmpc.loss``).

Chunk and flush policy (what a SIGKILL or power loss can cost). A chunk is closed when its
uncompressed size reaches ``CHUNK_SIZE_BYTES`` or, at the next ``tick``, when it has been
open ``CHUNK_MAX_AGE_S``; each closed chunk goes straight to the kernel (no user-space
buffer: ``_DurableFile``) and is ``fdatasync``-ed (in a background thread). So a killed logger loses only the open
chunk, i.e. at most 0.5 s or 512 KiB of samples; ``mmpc recover`` makes the rest a valid
file. ``close()`` (SIGINT/SIGTERM in the node) writes the summary and indexes.

Loss: per publisher stream (key, gid) the attachment's sequence must grow by one; a jump
of n + 1 counts n lost samples, a sequence at or below the last counts as out of order.
The first sample of a stream sets its baseline (samples sent before the logger subscribed
are not counted as lost, as with rosbag2). The counts go into the file as ``mmpc.loss``
metadata records, every ``LOSS_METADATA_PERIOD_S`` while recording and once at close
(``final = true``); the node also puts them on diagnostics.

Metadata records at open: ``mmpc.run`` (versions, robot, seed, start time),
``mmpc.launch_config`` and ``mmpc.urdf`` (path and full text).
"""
from __future__ import annotations

import json
import os
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer

import mmpc
from mmpc.errors import MessageError, MmpcError
from mmpc.logger import samples as smp
from mmpc.logger.params import CHUNK_MAX_AGE_S, CHUNK_SIZE_BYTES, LOSS_METADATA_PERIOD_S
from mmpc.msgs import codec, ros2
from mmpc.paths import REPO_ROOT

PROFILE = "ros2"
MESSAGE_ENCODING = "cdr"
SCHEMA_ENCODING = "ros2msg"
LIBRARY = f"{smp.LIBRARY_NAME}/{mmpc.__version__}"

META_RUN, META_LAUNCH, META_URDF, META_LOSS = "mmpc.run", "mmpc.launch_config", "mmpc.urdf", "mmpc.loss"
META_ROSBAG2 = "rosbag2"  # rosbag2's own record: {"serialized_metadata": <BagMetadata YAML>}
ROSBAG2_METADATA_VERSION = 9

# Why a sample was not written (McapRecorder.stray).
STRAY_NO_TYPE = "no_type"  # neither the encoding nor the key names a ROS 2 type
STRAY_UNKNOWN_TYPE = "unknown_type"  # a type the typestore does not know: no schema
STRAY_TYPE_MISMATCH = "type_mismatch"  # another type than the topic's channel
STRAY_TOO_MANY_STREAMS = "too_many_streams"  # more than MAX_STREAMS publishers on one topic


class RecorderError(MmpcError, OSError):
    """The output file cannot be created or written."""


def git_describe(repo: Path = REPO_ROOT) -> str:
    """``git describe --always --dirty`` of the source tree, "" when unavailable."""
    try:
        out = subprocess.run(["git", "-C", str(repo), "describe", "--always", "--dirty", "--tags"],
                             capture_output=True, text=True, timeout=5.0, check=False)
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


@dataclass(frozen=True)
class RunInfo:
    """What the file records about the run besides its samples."""

    robot: str = ""
    seed: int | None = None
    launch_config_path: str = ""
    launch_config_text: str = ""
    urdf_path: str = ""
    urdf_text: str = ""
    mmpc_version: str = mmpc.__version__
    git_describe: str = ""
    extra: dict[str, str] = field(default_factory=dict)


@dataclass
class StreamLoss:
    """Loss bookkeeping of one publisher stream (key, gid)."""

    key: str
    topic: str
    gid: str  # hex
    received: int = 0
    lost: int = 0
    out_of_order: int = 0
    first_sequence: int = 0
    last_sequence: int = 0

    def update(self, seq: int) -> int:
        """Account for sample ``seq``; returns how many samples this one shows were lost."""
        self.received += 1
        if self.received == 1:
            self.first_sequence = self.last_sequence = seq
            return 0
        if seq <= self.last_sequence:
            self.out_of_order += 1
            return 0
        gap = seq - self.last_sequence - 1
        self.lost += gap
        self.last_sequence = seq
        return gap


class _DurableFile:
    """The writer's output: every write goes straight to the kernel (no user-space buffer).

    ``sync()`` asks a background thread to ``fdatasync`` (which releases the GIL, so the
    recording loop does not wait for the disk); ``close()`` syncs once more and closes.
    Not a ``RawIOBase`` on purpose: ``mcap.Writer`` would wrap one in a ``BufferedWriter``.
    """

    def __init__(self, path: Path, durable: bool) -> None:
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.pos = 0
        self.unsynced = 0  # bytes written since the last sync()
        self.durable = durable
        self._wake = threading.Event()
        self._done = False
        self.sync_error: OSError | None = None
        self._thread = threading.Thread(target=self._syncer, name="mcap-fdatasync", daemon=True) if durable else None
        if self._thread is not None:
            self._thread.start()

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
        self.pos += len(data)
        self.unsynced += len(data)
        return len(data)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:  # nothing is buffered
        pass

    def sync(self) -> None:
        if self.unsynced and self.durable:
            self._wake.set()
        self.unsynced = 0

    def _syncer(self) -> None:
        while not self._done:
            self._wake.wait()
            self._wake.clear()
            try:
                os.fdatasync(self.fd)
            except OSError as exc:  # reported by close()
                self.sync_error = exc

    def close(self) -> None:
        if self._thread is not None:
            self._done = True
            self._wake.set()
            self._thread.join()
            os.fdatasync(self.fd)
        os.close(self.fd)


class McapRecorder:
    """Writes samples to one MCAP file; ``close()`` (or ``with``) finishes it."""

    def __init__(self, path: str | os.PathLike, run: RunInfo | None = None, *,
                 chunk_size: int = CHUNK_SIZE_BYTES, chunk_max_age_s: float = CHUNK_MAX_AGE_S,
                 loss_period_s: float = LOSS_METADATA_PERIOD_S, fsync: bool = True,
                 clock: Callable[[], float] = time.monotonic, namespaced: bool = False) -> None:
        self.path = Path(path)
        self.namespaced = namespaced  # topics /<robot>/<name> (several robots in one file), else /<name>
        self.run = run or RunInfo()
        self._chunk_max_age_s, self._loss_period_s, self._clock = chunk_max_age_s, loss_period_s, clock
        try:
            self._file = _DurableFile(self.path, fsync)
        except OSError as exc:
            raise RecorderError(f"{self.path}: cannot create the log file: {exc.strerror}") from exc
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)  # type: ignore[arg-type]
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}  # type name -> schema id
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, type name)
        self._channel_qos: dict[str, ros2.Qos] = {}  # topic -> its offered QoS
        self._kinds: dict[tuple[str, str], tuple[str, str | None]] = {}  # (key, encoding) -> (topic, type)
        self._stream_ids: dict[tuple, int] = {}  # (topic, key, encoding, gid, high, mode) -> index
        self._stream_count: dict[str, int] = {}  # topic -> streams so far
        self._topic_messages: dict[str, int] = {}  # topic -> messages written
        self._streams: dict[tuple[str, bytes], StreamLoss] = {}
        self._last_log_time_ns = 0
        self._first_log_time_ns: int | None = None
        self._chunk_opened_s: float | None = None  # when the open chunk got its first message
        self._last_loss_s = clock()
        self._loss_dirty = False
        self.messages = 0
        self.bytes_in = 0  # payload bytes recorded
        self.foreign_attachments = 0
        self.stray: dict[str, int] = {}  # "<topic> <reason>" -> samples not written
        self._new_lost = self._new_stray = 0  # since take_new_losses()
        self.closed = False
        self._write_run_metadata()

    # -- recording ---------------------------------------------------------------------
    def record(self, key: str, encoding: str, attachment: bytes | None, payload: bytes, log_time_ns: int) -> None:
        """Write one sample; ``log_time_ns`` is its arrival (wall clock, ns)."""
        att = None
        if attachment is not None:
            try:
                att = codec.Attachment.from_bytes(attachment)
            except MessageError:  # another format: keep the payload, count it
                self.foreign_attachments += 1
        mode = smp.ATT_RMW if att is not None else (smp.ATT_NONE if attachment is None else smp.ATT_FOREIGN)
        kind = self._kinds.get((key, encoding))
        if kind is None:  # parsed once per (key, encoding)
            kind = self._kinds[(key, encoding)] = (smp.ros_topic(key, namespaced=self.namespaced),
                                                   smp.type_of(key, encoding))
        topic, sample_type = kind
        if att is not None:  # loss is counted on what arrived, written or not (a stray is no gap)
            stream = self._streams.get((key, att.gid))
            if stream is None:
                stream = self._streams[(key, att.gid)] = StreamLoss(key, topic, att.gid.hex())
            self._new_lost += stream.update(att.sequence_number)
            self._loss_dirty = True
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._register_channel(topic, key, encoding)
            if channel is None:
                return
        channel_id, type_name = channel
        if sample_type != type_name:
            self._count_stray(topic, STRAY_TYPE_MISMATCH)
            return
        gid = att.gid if att is not None else None
        seq_high, seq_low = smp.split_sequence(att.sequence_number) if att is not None else (0, 0)
        index = self._stream_ids.get((topic, key, encoding, gid, seq_high, mode))
        if index is None:
            index = self._register_stream(topic, key, encoding, gid, seq_high, mode)
            if index is None:
                return
        # strictly increasing log times: every reader then gives the arrival order
        log_time_ns = max(log_time_ns, self._last_log_time_ns + 1)
        self._last_log_time_ns = log_time_ns
        if self._first_log_time_ns is None:
            self._first_log_time_ns = log_time_ns
        self._writer.add_message(channel_id, log_time=log_time_ns, data=payload,
                                 publish_time=att.source_timestamp_ns if att is not None else log_time_ns,
                                 sequence=(index << smp.SEQUENCE_LOW_BITS) | seq_low)
        self._topic_messages[topic] += 1
        self.messages += 1
        self.bytes_in += len(payload)
        if self._file.unsynced:  # the writer just closed a full chunk
            self._after_chunk_closed()
        elif self._chunk_opened_s is None:
            self._chunk_opened_s = self._clock()

    def tick(self) -> None:
        """Periodic duties (call a few times a second, also when idle): close an old chunk,
        write the loss counts."""
        now = self._clock()
        if self._chunk_opened_s is not None and now - self._chunk_opened_s >= self._chunk_max_age_s:
            self._close_chunk()
        if self._loss_dirty and now - self._last_loss_s >= self._loss_period_s:
            self._write_loss(final=False)

    def has_seen(self, key: str, attachment: bytes | None) -> bool:
        """Whether a sample with this attachment (publisher, sequence) was already recorded
        (a latched sample fetched with a ``get`` may also arrive live)."""
        try:
            att = codec.Attachment.from_bytes(attachment)
        except MessageError:
            return False
        stream = self._streams.get((key, att.gid))
        return stream is not None and att.sequence_number <= stream.last_sequence

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record (written at once, outside the chunks)."""
        self._writer.add_metadata(name, data)
        self._file.sync()

    def take_new_losses(self) -> tuple[int, int]:
        """(samples lost, stray samples) since the last call: what the node reports at once."""
        out = (self._new_lost, self._new_stray)
        self._new_lost = self._new_stray = 0
        return out

    def loss(self) -> list[StreamLoss]:
        """Current loss counts, one entry per publisher stream."""
        return list(self._streams.values())

    def close(self) -> None:
        """Write the final loss counts, the summary and the indexes; idempotent."""
        if self.closed:
            return
        self.closed = True
        self._write_loss(final=True)
        self._write_rosbag2_metadata()
        self._writer.finish()
        self._file.sync()
        self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ---------------------------------------------------------------------
    def _count_stray(self, topic: str, reason: str) -> None:
        what = f"{topic} {reason}"
        self.stray[what] = self.stray.get(what, 0) + 1
        self._new_stray += 1
        self._loss_dirty = True

    def _register_channel(self, topic: str, key: str, encoding: str) -> tuple[int, str] | None:
        """The topic's channel (its first sample names the type), or None (counted as stray)."""
        type_name = smp.type_of(key, encoding)
        if type_name is None:
            self._count_stray(topic, STRAY_NO_TYPE)
            return None
        if not codec.known(type_name):
            self._count_stray(topic, STRAY_UNKNOWN_TYPE)
            return None
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._schemas[type_name] = self._writer.register_schema(
                type_name, SCHEMA_ENCODING, codec.msgdef(type_name).encode())
        self._channel_qos[topic] = qos = self._qos_of(key)
        metadata = {smp.META_QOS: ros2.qos_yaml([qos]),
                    smp.META_TYPE_HASH: ros2.type_hash(type_name), smp.META_KEY: key}
        channel_id = self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id, metadata)
        self._channels[topic] = (channel_id, type_name)
        self._topic_messages[topic] = 0
        return self._channels[topic]

    @staticmethod
    def _qos_of(key: str) -> ros2.Qos:
        row = smp.table_topic(key)
        return ros2.qos_of(row) if row is not None else ros2.Qos(history="keep_last", depth=10)

    def _register_stream(self, topic: str, key: str, encoding: str, gid: bytes | None, seq_high: int,
                         mode: str) -> int | None:
        index = self._stream_count.get(topic, 0)
        if index >= smp.MAX_STREAMS:
            self._count_stray(topic, STRAY_TOO_MANY_STREAMS)
            return None
        self._stream_count[topic] = index + 1
        self._stream_ids[(topic, key, encoding, gid, seq_high, mode)] = index
        # written outside the chunks, so before the chunk holding its first message
        self._writer.add_metadata(smp.META_STREAM, {
            "topic": topic, "index": str(index), smp.META_KEY: key, smp.META_ENCODING: encoding,
            smp.META_GID: gid.hex() if gid else "", smp.META_SEQ_HIGH: str(seq_high), smp.META_ATTACHMENT: mode})
        return index

    def _write_rosbag2_metadata(self) -> None:
        """rosbag2's ``update_metadata`` record: the BagMetadata YAML (rosbag2_storage/yaml.hpp)."""
        start = self._first_log_time_ns or 0
        duration = (self._last_log_time_ns - start) if self._first_log_time_ns is not None else 0
        topics_info = []
        for topic, (_, type_name) in self._channels.items():
            topics_info.append({"topic_metadata": {
                "name": topic, "type": type_name, "serialization_format": MESSAGE_ENCODING,
                "offered_qos_profiles": [ros2.qos_dict(self._channel_qos[topic])],
                "type_description_hash": ros2.type_hash(type_name)},
                "message_count": self._topic_messages[topic]})
        meta = {
            "version": ROSBAG2_METADATA_VERSION, "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration}, "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.messages, "topics_with_message_count": topics_info,
            "compression_format": "", "compression_mode": "", "relative_file_paths": [self.path.name],
            "files": [{"path": self.path.name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": self.messages}],
            "custom_data": {"mmpc_version": self.run.mmpc_version, "robot": self.run.robot},
            "ros_distro": ros2.ROS_DISTRO,
        }
        self._writer.add_metadata(META_ROSBAG2, {"serialized_metadata": yaml.safe_dump(meta, sort_keys=False)})

    def _close_chunk(self) -> None:
        # mcap 1.6 has no public "close the open chunk" (foxglove/mcap PR #1839 adds
        # Writer.flush()); the C++ writer's closeLastChunk() is what this does.
        flush = getattr(self._writer, "flush", None)
        if callable(flush):
            flush()
        else:
            self._writer._Writer__finalize_chunk()  # type: ignore[attr-defined]
        self._after_chunk_closed()

    def _after_chunk_closed(self) -> None:
        self._file.sync()
        self._chunk_opened_s = None

    def _write_run_metadata(self) -> None:
        r = self.run
        self._writer.add_metadata(META_RUN, {
            "mmpc_version": r.mmpc_version, "git_describe": r.git_describe, "robot": r.robot,
            "seed": "" if r.seed is None else str(r.seed), "start_time_ns": str(time.time_ns()),
            "launch_config_path": r.launch_config_path, "urdf_path": r.urdf_path, **r.extra,
        })
        if r.launch_config_text:
            self._writer.add_metadata(META_LAUNCH, {"path": r.launch_config_path, "text": r.launch_config_text})
        if r.urdf_text:
            self._writer.add_metadata(META_URDF, {"path": r.urdf_path, "text": r.urdf_text})
        self._file.sync()

    def _write_loss(self, *, final: bool) -> None:
        streams = [asdict(s) for s in self._streams.values()]
        self._writer.add_metadata(META_LOSS, {
            "final": str(final).lower(), "time_ns": str(time.time_ns()),
            "received": str(sum(s["received"] for s in streams)), "lost": str(sum(s["lost"] for s in streams)),
            "out_of_order": str(sum(s["out_of_order"] for s in streams)),
            "foreign_attachments": str(self.foreign_attachments), "streams": json.dumps(streams),
            "stray": json.dumps(self.stray, sort_keys=True),
        })
        self._file.sync()
        self._last_loss_s = self._clock()
        self._loss_dirty = False
