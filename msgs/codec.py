"""CDR codec, zenoh encodings and attachments: the wire format of every mmpc sample.

- Payload: the ROS 2 message serialized as CDR (little endian, with the 4-byte encapsulation
  header) by ``rosbags``; the types are ROS 2 Jazzy's standard types plus the project's own
  ``mmpc_msgs/msg/*`` from ``msgs/msg/*.msg``.
- Encoding: ``application/cdr;<type>``, e.g. ``application/cdr;sensor_msgs/msg/JointState``
  (zenoh's ``Encoding.APPLICATION_CDR`` with the ROS 2 type name as its schema).
- Attachment: rmw_zenoh's layout (zenoh-ext serialization of int64 sequence number, int64
  source timestamp in ns, then the 16-byte publisher gid as a length-prefixed sequence):
  33 bytes, see :class:`Attachment`.

Everything here is pure (no session): nodes, tests, the logger and replay share it.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, fields, is_dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, cast

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
from rosbags.typesys.store import Typestore

from mmpc.errors import MessageError

#: The package name of the project's own message types (ROS 2 naming: mmpc_msgs/msg/Command).
PACKAGE = "mmpc_msgs"
#: Folder of the project's .msg files (also installed as package data of mmpc.msgs).
MSG_DIR = Path(__file__).resolve().parent / "msg"
#: The ROS 2 distribution whose standard message definitions are on the wire.
ROS_DISTRO = Stores.ROS2_JAZZY
#: zenoh encoding prefix of every payload; the type name follows after ';'.
CDR_ENCODING = "application/cdr"


def _build_typestore() -> Typestore:
    store = get_typestore(ROS_DISTRO)
    own: dict = {}
    for path in sorted(MSG_DIR.glob("*.msg")):
        own.update(get_types_from_msg(path.read_text(), f"{PACKAGE}/msg/{path.stem}"))
    store.register(own)
    return store


#: The one typestore: standard ROS 2 types + mmpc_msgs. Use :func:`msg_class` / :func:`new`.
TYPESTORE: Typestore = _build_typestore()


# --------------------------------------------------------------------------- type names
def encoding_for(typename: str) -> str:
    """zenoh encoding string of a sample of ROS 2 type ``typename``."""
    return f"{CDR_ENCODING};{typename}"


def typename_of(encoding: str) -> str | None:
    """The ROS 2 type named by an encoding string, or None when it is not ``application/cdr;T``."""
    head, sep, schema = str(encoding).partition(";")
    if head != CDR_ENCODING or not sep or not schema:
        return None
    return schema


def known(typename: str) -> bool:
    return typename in TYPESTORE.fielddefs


def msg_class(typename: str) -> Any:
    """The rosbags dataclass of a ROS 2 type (``'mmpc_msgs/msg/Command'``)."""
    try:
        return TYPESTORE.types[typename]
    except KeyError:
        raise MessageError(f"unknown message type '{typename}' (expected a ROS 2 Jazzy type or mmpc_msgs/msg/*)") from None


@lru_cache(maxsize=None)
def msgdef(typename: str) -> str:
    """ROS 2 ``.msg`` text of ``typename`` with its dependencies (the MCAP ``ros2msg`` schema)."""
    msg_class(typename)
    return TYPESTORE.generate_msgdef(typename, ros_version=2)[0]


# --------------------------------------------------------------------------- serialization
def encode(msg: Any) -> bytes:
    """CDR bytes of a rosbags message (its type is ``msg.__msgtype__``)."""
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def decode(data: bytes | memoryview, typename: str) -> Any:
    """Decode CDR bytes as ``typename``; raises :class:`MessageError` on any malformed input."""
    try:
        return TYPESTORE.deserialize_cdr(data, typename)
    except Exception as exc:  # rosbags raises SerdeError, struct.error, UnicodeDecodeError, ...
        raise MessageError(f"undecodable {typename} payload ({len(data)} bytes): {exc}") from None


# --------------------------------------------------------------------------- construction
_NUMPY_DTYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8,
    "int8": np.int8, "uint8": np.uint8, "int16": np.int16, "uint16": np.uint16,
    "int32": np.int32, "uint32": np.uint32, "int64": np.int64, "uint64": np.uint64,
    "float32": np.float32, "float64": np.float64,
}


def _zero_of(node: tuple) -> Any:
    kind, detail = node
    if kind == Nodetype.BASE:  # detail: (name, string bound)
        name = detail[0]
        if name == "string" or name == "wstring":
            return ""
        if name == "bool":
            return False
        return 0.0 if name.startswith("float") else 0
    if kind == Nodetype.NAME:  # detail: nested type name
        return new(detail)
    sub, count = detail  # ARRAY (count = fixed length) or SEQUENCE (count = bound, start empty)
    n = count if kind == Nodetype.ARRAY else 0
    if sub[0] == Nodetype.BASE and sub[1][0] in _NUMPY_DTYPES:
        return np.zeros(n, dtype=_NUMPY_DTYPES[sub[1][0]])
    return [_zero_of(sub) for _ in range(n)]


def new(typename: str, **values: Any) -> Any:
    """A message of ``typename`` with every field zero / empty, then ``values`` set.

    Numeric arrays are numpy arrays (length fixed by the type; sequences start empty), nested
    messages are zero messages. Lists and tuples given for numeric array fields become numpy
    arrays of the right dtype. Unknown field names raise :class:`MessageError`.
    """
    cls = msg_class(typename)
    _, fdefs = TYPESTORE.fielddefs[typename]
    kwargs = {name: _zero_of(node) for name, node in fdefs}
    for name, value in values.items():
        if name not in kwargs:
            raise MessageError(f"{typename} has no field '{name}' (fields: {', '.join(kwargs)})")
        zero = kwargs[name]
        if isinstance(zero, np.ndarray) and not isinstance(value, np.ndarray):
            value = np.asarray(value, dtype=zero.dtype)
        kwargs[name] = value
    return cls(**kwargs)


# --------------------------------------------------------------------------- time
def ns_to_time(ns: int) -> Any:
    """``builtin_interfaces/msg/Time`` of integer nanoseconds (floor division, nanosec >= 0)."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return msg_class("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def time_to_ns(t: Any) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/msg/Time``."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def header(stamp_ns: int, frame_id: str = "") -> Any:
    """``std_msgs/msg/Header`` with a stamp in integer nanoseconds."""
    return msg_class("std_msgs/msg/Header")(stamp=ns_to_time(stamp_ns), frame_id=frame_id)


def stamp_ns_of(msg: Any) -> int | None:
    """The data stamp of a message in ns: ``header.stamp``, or ``clock`` for a Clock; else None.

    Used to detect stamps going backwards per publisher (types without a stamp, e.g.
    std_msgs/String, are checked by their attachment's source timestamp instead).
    """
    h = getattr(msg, "header", None)
    if h is not None and hasattr(h, "stamp"):
        return time_to_ns(h.stamp)
    c = getattr(msg, "clock", None)
    if c is not None and hasattr(c, "nanosec"):
        return time_to_ns(c)
    return None


# --------------------------------------------------------------------------- validation
def find_non_finite(msg: Any) -> str | None:
    """Path and value of the first NaN or infinite float in a message (``'base_twist[1]=nan'``), or None.

    Generic over every type: walks the float fields of the message's type definition
    recursively (nested messages, sequences of messages, float arrays, float scalars);
    fields that cannot hold a float are skipped.
    """
    return _find_non_finite(msg, _float_plan(msg.__msgtype__), "")


def _find_non_finite(msg: Any, plan: tuple, prefix: str) -> str | None:
    for kind, name, sub in plan:
        value = getattr(msg, name)
        if kind == "scalar":
            if not math.isfinite(value):
                return f"{prefix}{name}={value}"
        elif kind == "array":
            if value.size and not np.isfinite(value).all():
                i = int(np.flatnonzero(~np.isfinite(value))[0])
                return f"{prefix}{name}[{i}]={value.flat[i]}"
        elif kind == "msg":
            found = _find_non_finite(value, sub, f"{prefix}{name}.")
            if found:
                return found
        else:  # "msgs": array or sequence of messages
            for i, item in enumerate(value):
                found = _find_non_finite(item, sub, f"{prefix}{name}[{i}].")
                if found:
                    return found
    return None


@lru_cache(maxsize=None)
def _float_plan(typename: str) -> tuple:
    """(kind, field, sub-plan) for every field of ``typename`` that can hold a float."""
    plan = []
    # rosbags types a field as a union that its kind discriminates, which mypy cannot follow: the casts say which
    for name, (kind, detail) in TYPESTORE.fielddefs[typename][1]:
        if kind == Nodetype.BASE:
            if cast("tuple[str, int]", detail)[0].startswith("float"):
                plan.append(("scalar", name, ()))
        elif kind == Nodetype.NAME:
            sub = _float_plan(cast(str, detail))
            if sub:
                plan.append(("msg", name, sub))
        else:  # a sequence or an array: ((element kind, element detail), length)
            (subkind, subdetail), _ = cast("tuple[tuple[Any, Any], int]", detail)
            if subkind == Nodetype.BASE:
                if subdetail[0].startswith("float"):
                    plan.append(("array", name, ()))
            else:
                sub = _float_plan(subdetail)
                if sub:
                    plan.append(("msgs", name, sub))
    return tuple(plan)


# --------------------------------------------------------------------------- attachment
GID_SIZE = 16
_ATTACHMENT = struct.Struct("<qqB16s")  # int64 seq, int64 ts_ns, LEB128 length (=16), 16 bytes


@dataclass(frozen=True, slots=True)
class Attachment:
    """The per-sample attachment, byte-compatible with rmw_zenoh (ROS 2 Jazzy and later).

    Layout (33 bytes, zenoh-ext serialization as written by rmw_zenoh's ``AttachmentData``):

    ===== ====== =====================================================================
    bytes type   meaning
    ===== ====== =====================================================================
    0-7   int64  sequence_number: 1 for a publisher's first sample, +1 per sample (LE)
    8-15  int64  source_timestamp: publisher's wall clock at publication, ns since epoch (LE)
    16    uint8  0x10: length prefix of the gid sequence (LEB128 varint of 16)
    17-32 bytes  source_gid: 16 bytes identifying the publisher (random per publisher)
    ===== ====== =====================================================================
    """

    sequence_number: int
    source_timestamp_ns: int
    gid: bytes

    def to_bytes(self) -> bytes:
        return _ATTACHMENT.pack(self.sequence_number, self.source_timestamp_ns, GID_SIZE, self.gid)

    @classmethod
    def from_bytes(cls, data: bytes | None) -> "Attachment":
        if data is None:
            raise MessageError("sample has no attachment (expected 33 bytes: int64 seq, int64 ns, 16-byte gid)")
        if len(data) != _ATTACHMENT.size:
            raise MessageError(f"attachment of {len(data)} bytes (expected {_ATTACHMENT.size}: int64 seq, int64 ns, 16-byte gid)")
        seq, ts, n, gid = _ATTACHMENT.unpack(data)
        if n != GID_SIZE:
            raise MessageError(f"attachment gid length prefix {n} (expected {GID_SIZE})")
        return cls(seq, ts, gid)


def to_plain(msg: Any) -> Any:
    """A message as plain Python data: dicts of fields, lists, ints, floats, strings.

    Constants and ``__msgtype__`` are left out; numpy arrays become lists. For printing,
    JSON and comparing two messages field by field (``to_plain(a) == to_plain(b)``).
    """
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, (list, tuple)):
        return [to_plain(x) for x in msg]
    if is_dataclass(msg):
        return {f.name: to_plain(getattr(msg, f.name)) for f in fields(msg)}
    if isinstance(msg, np.generic):
        return msg.item()
    return msg
