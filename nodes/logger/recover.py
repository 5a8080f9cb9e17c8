"""``mmpc recover FILE [-o OUT]``: rewrite a cut MCAP file (SIGKILL, power loss) into a valid one.

A recording that was not closed has no summary, no index and no footer, and its last record
may be cut anywhere. This reads the file front to back with the ``mcap`` stream reader,
leniently: every record up to the first one that is incomplete or fails its CRC is kept,
the rest is dropped. A chunk is all or nothing (its CRC covers the whole chunk), so the loss
is at most the chunk being written when the process died (see ``mmpc.logger.recorder`` for
the chunk and flush policy that bounds it). The records kept are written, in their order,
into a fresh file with a summary and indexes; a ``mmpc.recovered`` metadata record says
what was done. The input is never modified.

Like ``mcap recover`` of the Go CLI, but in-process with the library the logger writes with.
"""
from __future__ import annotations

import argparse
import os
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, DataEnd, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from mmpc.errors import MmpcError

RECOVERED_METADATA = "mmpc.recovered"


class RecoverError(MmpcError, ValueError):
    """The input is not an MCAP file at all (bad magic or no header)."""


@dataclass(frozen=True)
class RecoverResult:
    messages: int  # messages written to the output
    schemas: int
    channels: int
    metadata: int
    attachments: int
    complete: bool  # the input had its footer: nothing was cut
    bytes_read: int  # input bytes up to the end of the last complete record
    bytes_total: int  # input size
    error: str  # why reading stopped early ("" when complete)


class _CountingFile:
    """A read-only file wrapper that remembers how many bytes were consumed."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "rb")
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        self.pos += len(data)
        return data

    def close(self) -> None:
        self._f.close()


def recover(path_in: str | os.PathLike, path_out: str | os.PathLike, *, chunk_size: int = 1024 * 1024) -> RecoverResult:
    """Copy every complete record of ``path_in`` into a finished MCAP file at ``path_out``."""
    path_in, path_out = Path(path_in), Path(path_out)
    if path_in.resolve() == path_out.resolve():
        raise RecoverError(f"{path_out}: the output must differ from the input")
    bytes_total = path_in.stat().st_size
    src = _CountingFile(path_in)
    records = StreamReader(src, validate_crcs=True).records  # type: ignore[arg-type]
    counts = dict(messages=0, schemas=0, channels=0, metadata=0, attachments=0)
    complete, error, bytes_read = False, "", 0
    schema_ids: dict[int, int] = {0: 0}  # input id -> output id (0 = no schema)
    channel_ids: dict[int, int] = {}
    writer: Writer | None = None
    try:
        try:
            first = next(records)
        except Exception as exc:  # noqa: BLE001 - any failure here means "not MCAP"
            raise RecoverError(f"{path_in}: not an MCAP file (no magic and header): {exc or type(exc).__name__}") from exc
        if not isinstance(first, Header):
            raise RecoverError(f"{path_in}: not an MCAP file: first record is {type(first).__name__}, expected Header")
        out = open(path_out, "wb")
        writer = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start(profile=first.profile, library=first.library)
        bytes_read = src.pos
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001 - the cut shows up as any parse error
                error = f"{type(exc).__name__}: {exc}".strip(": ")
                break
            if isinstance(record, Schema):
                if record.id not in schema_ids:
                    schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                    counts["schemas"] += 1
            elif isinstance(record, Channel):
                if record.id not in channel_ids:
                    channel_ids[record.id] = writer.register_channel(
                        record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0), dict(record.metadata)
                    )
                    counts["channels"] += 1
            elif isinstance(record, Message):
                if record.channel_id in channel_ids:
                    writer.add_message(
                        channel_ids[record.channel_id], log_time=record.log_time, data=record.data,
                        publish_time=record.publish_time, sequence=record.sequence,
                    )
                    counts["messages"] += 1
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, dict(record.metadata))
                counts["metadata"] += 1
            elif isinstance(record, Attachment):
                writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)
                counts["attachments"] += 1
            elif isinstance(record, DataEnd):
                complete = True  # the data section ended cleanly; the summary after it is rebuilt anyway
            # chunk/message indexes, statistics and summary offsets are rebuilt by the writer
            bytes_read = src.pos
        writer.add_metadata(RECOVERED_METADATA, {
            "source": str(path_in), "bytes_read": str(bytes_read), "bytes_total": str(bytes_total),
            "complete": str(complete).lower(), "error": error, "messages": str(counts["messages"]),
        })
        writer.finish()
        out.close()
    finally:
        src.close()
    return RecoverResult(**counts, complete=complete, bytes_read=bytes_read, bytes_total=bytes_total, error=error)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="the MCAP file to repair (left untouched)")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="where to write the repaired file (default: FILE with .recovered.mcap)")


def run(args: argparse.Namespace) -> int:
    src: Path = args.file
    if not src.is_file():
        raise RecoverError(f"{src}: no such file")
    dst: Path = args.output or src.with_name(src.stem + ".recovered.mcap")
    res = recover(src, dst)
    state = "was complete" if res.complete else f"was cut after byte {res.bytes_read} of {res.bytes_total} ({res.error})"
    print(f"{src} {state}; wrote {dst}: {res.messages} messages on {res.channels} channels, "
          f"{res.metadata} metadata, {res.attachments} attachments")
    return 0
