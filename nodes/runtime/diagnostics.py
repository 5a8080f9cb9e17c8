"""Building the ``diagnostics`` messages of a node (pure: plain inputs, rosbags messages out)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable

from mmpc.msgs import codec
from mmpc.runtime.inputs import TopicChecker

_STATUS = codec.msg_class("diagnostic_msgs/msg/DiagnosticStatus")
OK, WARN, ERROR, STALE = _STATUS.OK, _STATUS.WARN, _STATUS.ERROR, _STATUS.STALE
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


@dataclass
class Status:
    """One line of a node's health: level (OK/WARN/ERROR/STALE), message, key-value details."""

    level: int
    message: str
    values: dict[str, Any] = field(default_factory=dict)


def status_msg(name: str, status: Status, hardware_id: str) -> Any:
    kv = codec.msg_class("diagnostic_msgs/msg/KeyValue")
    return _STATUS(level=int(status.level), name=name, message=status.message, hardware_id=hardware_id,
                   values=[kv(key=str(k), value=str(v)) for k, v in status.values.items()])


def inputs_status(checkers: Iterable[TopicChecker], new_problems: bool) -> Status:
    """The input checks of a node: WARN while new problems appeared since the last report."""
    values: dict[str, Any] = {}
    latest = None
    for c in checkers:
        for what, n in c.counts().items():
            values[f"{c.topic_name}/{what}"] = n
        if c.last_problem:
            latest = c.last_problem
    if new_problems and latest:
        return Status(WARN, latest, values)
    return Status(OK, "inputs OK" if latest is None else f"inputs OK (last problem: {latest})", values)


def array_msg(stamp_ns: int, statuses: list[Any]) -> Any:
    return codec.new("diagnostic_msgs/msg/DiagnosticArray", header=codec.header(stamp_ns), status=statuses)
