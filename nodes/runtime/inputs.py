"""Checking received samples: the pure core of every subscription (no zenoh here).

A sample is accepted as a :class:`Received` or rejected with one of :data:`REASONS`, in this
order: not a put, wrong encoding (type), bad attachment, undecodable CDR, NaN/inf in a float
field, duplicate sequence number, data stamp ahead of the node's clock (only where the
subscription asks for it: ``max_future_s``), data stamp going backwards. Sequence gaps are
counted as loss (the sample itself is accepted).

A stamp refused as ``stamp_future`` is not remembered, so one sample stamped far ahead cannot
make its publisher's later samples look ``stamp_backwards``. The future check is opt-in
because only the node knows which topics share its clock's time base: in lockstep, a
``reference`` a user publishes may well be stamped with the wall clock.
See msgs/README.md, "What a node does with a bad sample".
"""
from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable

from mmpc.errors import MessageError
from mmpc.msgs import codec

#: Why a sample was dropped.
REASONS = ("not_put", "wrong_type", "bad_attachment", "undecodable", "non_finite", "duplicate", "stamp_future",
           "stamp_backwards")


@dataclass(slots=True)
class Received:
    """One accepted sample: the decoded message and where and when it came from."""

    msg: Any
    key: str
    typename: str
    sequence_number: int
    source_timestamp_ns: int  # publisher's wall clock at publication (attachment)
    gid: bytes  # publisher id (attachment)
    stamp_ns: int  # data stamp: header.stamp / Clock.clock, else the source timestamp
    receive_ns: int  # this process's wall clock when the sample was checked
    payload: bytes  # the CDR bytes as received


@dataclass(frozen=True, slots=True)
class Rejection:
    reason: str  # one of REASONS
    detail: str  # one line: what was wrong


class LossTracker:
    """Sequence numbers per ``(key, gid)``: gaps are losses, repeats are duplicates."""

    def __init__(self) -> None:
        self._last: dict[tuple[str, bytes], int] = {}
        self.lost = 0  # samples missing from every sequence so far

    def observe(self, key: str, gid: bytes, seq: int) -> tuple[str, int]:
        """``('ok', 0)``, ``('gap', n_missing)`` or ``('duplicate', 0)`` for a new sequence number."""
        last = self._last.get((key, gid))
        if last is None:
            self._last[(key, gid)] = seq
            return "ok", 0
        if seq <= last:
            return "duplicate", 0
        self._last[(key, gid)] = seq
        gap = seq - last - 1
        self.lost += gap
        return ("gap", gap) if gap else ("ok", 0)

    @property
    def publishers(self) -> int:
        return len(self._last)


#: The encoding zenoh reports for a sample published without one.
_ZENOH_DEFAULT_ENCODING = "zenoh/bytes"


class TopicChecker:
    """Checks every sample of one subscription and counts what it drops."""

    def __init__(self, topic_name: str, typename: str, *, check_stamps: bool = True,
                 max_future_s: float | None = None, now_ns: Callable[[], int | None] | None = None,
                 typed_key: bool = False) -> None:
        """``max_future_s`` with ``now_ns`` (the node's clock; None while unknown): refuse a
        sample whose own data stamp (header or clock; not the attachment's fallback, which is on
        the publisher's wall clock) is further than that ahead of ``now_ns()``.
        ``typed_key``: the subscribed key names the type (the ROS 2 wire), so a sample with no
        encoding (zenoh's default, as rmw_zenoh publishes) is accepted as that type too."""
        if (max_future_s is None) != (now_ns is None):
            raise ValueError("TopicChecker: give both max_future_s and now_ns, or neither")
        if max_future_s is not None and not (math.isfinite(max_future_s) and max_future_s >= 0.0):
            raise ValueError(f"TopicChecker: max_future_s must be a finite number >= 0, got {max_future_s!r}")
        self.topic_name = topic_name
        self.typename = typename
        self.encoding = codec.encoding_for(typename)
        self._untyped_ok = ("", _ZENOH_DEFAULT_ENCODING) if typed_key else ()
        self.check_stamps = check_stamps
        self.accepted = 0
        self.dropped: Counter[str] = Counter()
        self.loss = LossTracker()
        self.last_problem: str | None = None  # one line about the latest drop or loss
        self.problems = 0  # drops and gap events except duplicates (what diagnostics warn about)
        self._last_stamp: dict[bytes, int] = {}
        self.max_future_s = max_future_s
        self._max_future_ns = None if max_future_s is None else int(round(max_future_s * 1e9))
        self._now_ns = now_ns

    def check(self, payload: bytes, encoding: str, attachment: bytes | None, key: str,
              *, is_put: bool = True) -> Received | Rejection:
        """Accept or reject one sample (never raises on bad input)."""
        if not is_put:
            return self._reject("not_put", "a delete sample (expected put)")
        if encoding != self.encoding and encoding not in self._untyped_ok:
            return self._reject("wrong_type", f"encoding '{encoding}' (expected '{self.encoding}')")
        try:
            att = codec.Attachment.from_bytes(attachment)
        except MessageError as exc:
            return self._reject("bad_attachment", str(exc))
        status, gap = self.loss.observe(key, att.gid, att.sequence_number)
        if status == "duplicate":
            return self._reject("duplicate", f"sequence number {att.sequence_number} seen before from {att.gid.hex()[:8]}")
        if status == "gap":
            self.problems += 1
            self.last_problem = (f"{self.topic_name}: {gap} sample(s) lost before sequence number "
                                 f"{att.sequence_number} from publisher {att.gid.hex()[:8]}")
        try:
            msg = codec.decode(payload, self.typename)
        except MessageError as exc:
            return self._reject("undecodable", str(exc))
        bad = codec.find_non_finite(msg)
        if bad:
            return self._reject("non_finite", f"{bad}")
        data_stamp = codec.stamp_ns_of(msg)
        stamp = att.source_timestamp_ns if data_stamp is None else data_stamp
        if self._now_ns is not None and self._max_future_ns is not None and data_stamp is not None:  # both or neither
            now = self._now_ns()
            if now is not None and data_stamp - now > self._max_future_ns:
                return self._reject("stamp_future", f"stamp {data_stamp} ns is {(data_stamp - now) * 1e-9:.3f} s ahead "
                                    f"of this node's clock (> {self.max_future_s} s) from {att.gid.hex()[:8]}")
        if self.check_stamps:
            last = self._last_stamp.get(att.gid)
            if last is not None and stamp < last:
                return self._reject("stamp_backwards", f"stamp {stamp} ns < previous {last} ns from {att.gid.hex()[:8]}")
            self._last_stamp[att.gid] = stamp
        self.accepted += 1
        return Received(msg, key, self.typename, att.sequence_number, att.source_timestamp_ns, att.gid,
                        stamp, time.time_ns(), bytes(payload))

    def _reject(self, reason: str, detail: str) -> Rejection:
        self.dropped[reason] += 1
        if reason != "duplicate":  # duplicates are expected with latched topics: counted, not warned
            self.problems += 1
            self.last_problem = f"dropped a sample on '{self.topic_name}': {reason}: {detail}"
        return Rejection(reason, detail)

    def counts(self) -> dict[str, int]:
        """Cumulative counts: ``accepted``, ``lost`` and each drop reason seen."""
        out = {"accepted": self.accepted, "lost": self.loss.lost}
        out.update({r: self.dropped[r] for r in REASONS if self.dropped[r]})
        return out
