"""``mmpc replay FILE [--rate R | --max] [--topics ...] [--loop] [--robot NAME]``: play a log back on zenoh.

Every recorded sample is published again with its original key, encoding, attachment (the
sender's sequence number, timestamp and gid, rebuilt exactly: see ``mmpc.logger.samples``)
and payload bytes, in log-time order, paced by the recorded log times divided by ``--rate``
(default 1, real time) or as fast as possible with ``--max``. Keys of the topic table keep
the table's QoS (priority, express, congestion control); other keys get zenoh's defaults.
Latched topics (``robot_description``, ``tf_static``, ``reference``) also answer a ``get``
with their last replayed sample, so a node started during the replay still finds them.

- ``--topics``: only these (ROS 2 names ``/cmd``, table names ``cmd`` or zenoh keys).
  Feeding a live node: ``mmpc replay run.mcap --topics robot_state reference clock`` gives a
  fresh planner the inputs of the recorded run (to compare its commands with the recorded ones).
- ``--lockstep``: after each ``robot_state``, wait for the ``cmd`` answering it (its
  ``state_stamp``), as the lockstep plant does, instead of pacing by time: replaying a
  lockstep run's ``robot_state`` and ``clock`` into a fresh planner then reproduces the
  recorded commands byte for byte, however fast the planner solves, provided the planner's
  choices do not depend on the wall clock: run both with ``nmpc.time_budget_s: null`` (with
  a budget, a solve that overran in one run only takes a fallback there, and the warm starts
  after it differ). Realtime runs are not reproduced exactly (which snapshot a period acts
  on depends on timing); no tolerance is claimed for them.
- ``--robot NAME``: publish under ``mmpc/NAME/...`` instead of the recorded robot's prefix.
- ``--loop``: start again at the end. The repeats are identical (same attachments), so mmpc
  nodes drop them as duplicates; it is meant for viewers.

Order: per publisher, receivers always get the recorded order. Across topics of different
priorities sent at once, zenoh's per-priority queues may let one overtake another (when
recording as when replaying); ``--keep-order`` publishes every key at one priority (data,
blocking, batched, no latched answers) so that receivers get the recorded order across topics too.
"""
from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from mmpc.errors import ConfigError, MmpcError
from mmpc.logger.samples import RecordedSample, read_samples
from mmpc.msgs import ros2, topics
from mmpc.msgs.layout import Layout

if TYPE_CHECKING:
    import zenoh

    from mmpc.runtime.wire import Outbox


class ReplayError(MmpcError, ValueError):
    """The file cannot be replayed (names it and why)."""


def topic_filter(names: Iterable[str] | None) -> set[str] | None:
    """``--topics`` items as ROS 2 names or zenoh keys (what ``read_samples`` matches)."""
    if not names:
        return None
    out = set()
    for n in names:
        n = n.strip()
        out.add(n if n.startswith("/") or n.startswith(f"{topics.PREFIX}/") else "/" + n)
    return out


def remap_key(key: str, robot: str | None) -> str:
    """``mmpc/<recorded robot>/<name>`` -> ``mmpc/<robot>/<name>`` (other keys unchanged)."""
    if robot is None:
        return key
    try:
        _, name = topics.split_key(key)
    except ValueError:
        return key
    return topics.key(name, robot)


@dataclass
class Pacer:
    """When each sample is due: ``start + (log_time - first_log_time) / rate``; ``rate=None``: at once."""

    rate: float | None
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    _start_s: float | None = None
    _first_ns: int = 0

    def restart(self) -> None:
        self._start_s = None

    def due_s(self, log_time_ns: int) -> float:
        """Clock time at which the sample with this log time is due."""
        if self._start_s is None:
            self._start_s, self._first_ns = self.clock(), log_time_ns
        if self.rate is None:
            return self._start_s
        return self._start_s + (log_time_ns - self._first_ns) * 1e-9 / self.rate

    def wait(self, log_time_ns: int, should_stop: Callable[[], bool] = lambda: False) -> None:
        due = self.due_s(log_time_ns)
        while not should_stop():
            left = due - self.clock()
            if left <= 0:
                return
            self.sleep(min(left, 0.05))


@dataclass
class ReplayStats:
    published: int = 0
    loops: int = 0
    wall_s: float = 0.0
    by_topic: dict[str, int] = field(default_factory=dict)


class _Publishers:
    """One publisher per key: the table's QoS for table topics (via the runtime's Outbox)."""

    def __init__(self, session, robot_override: str | None, keep_order: bool = False) -> None:
        import zenoh

        from mmpc.runtime.wire import Outbox

        self._zenoh, self._Outbox = zenoh, Outbox
        self.session, self.robot_override, self.keep_order = session, robot_override, keep_order
        self._by_key: dict[str, tuple[zenoh.Publisher | None, Outbox | None]] = {}  # key -> (publisher, None) or (None, Outbox)

    def put(self, s: RecordedSample) -> None:
        key = remap_key(s.key, self.robot_override)
        entry = self._by_key.get(key)
        if entry is None:
            entry = self._by_key[key] = self._declare(key)
        pub, outbox = entry
        if outbox is not None:
            outbox.put_raw(s.payload, encoding=s.encoding, attachment=s.attachment)
            if outbox.topic.latched:
                outbox.last = (s.payload, s.attachment)  # answered to a `get` by serve()
        else:
            assert pub is not None  # one of the two is declared
            pub.put(s.payload, encoding=self._zenoh.Encoding(s.encoding), attachment=s.attachment)

    def _declare(self, key: str) -> tuple[zenoh.Publisher | None, Outbox | None]:
        row, layout = None, None
        if not self.keep_order:
            parsed = ros2.parse_key(key)  # a ROS 2 wire key: the same wire again (AdvancedPublisher if latched)
            if parsed is not None and parsed.name in topics.TOPICS and ros2.Ros2Wire(parsed.robot, parsed.domain_id).key(
                    topics.TOPICS[parsed.name]) == key:
                robot, row = parsed.robot, topics.TOPICS[parsed.name]
                layout = Layout("ros2", robot, parsed.domain_id)
            else:
                try:
                    robot, name = topics.split_key(key)
                    row = topics.topic(name)
                except (ValueError, ConfigError):
                    row = None
        if row is not None:
            return None, self._Outbox(self.session, row, robot, layout)
        z = self._zenoh
        return self.session.declare_publisher(key, congestion_control=z.CongestionControl.BLOCK,
                                              priority=z.Priority.DATA, express=False), None

    def serve(self) -> None:
        for _, outbox in self._by_key.values():
            if outbox is not None:
                outbox.serve_queries()

    def close(self) -> None:
        for pub, outbox in self._by_key.values():
            if outbox is not None:
                outbox.undeclare()
            elif pub is not None:
                pub.undeclare()


class LockstepGate:
    """``--lockstep``: after each ``robot_state``, wait for the ``cmd`` answering it.

    The lockstep plant's contract (CONTRIBUTING.md, "Clocks and timing modes"): a command
    answers the state whose stamp it carries in ``Command.state_stamp``. Waiting for it makes
    a replay into a planner independent of how fast the planner solves.
    """

    STATE, ANSWER = topics.topic("robot_state"), topics.topic("cmd")

    def __init__(self, session, robot: str, timeout_s: float) -> None:
        import zenoh

        self.timeout_s = timeout_s
        self.state_type = self.STATE.type
        self._sub = session.declare_subscriber(self.ANSWER.key(robot), zenoh.handlers.FifoChannel(4096))
        self._answered: set[int] = set()
        self.unanswered: list[int] = []  # stamps (ns) of states whose answer did not come within timeout_s

    def gates(self, s: RecordedSample) -> bool:
        return s.topic == self.STATE.ros_name

    def wait(self, s: RecordedSample, should_stop: Callable[[], bool]) -> bool:
        """Wait for the command answering state sample ``s``; False on timeout."""
        from mmpc.msgs import codec

        stamp = codec.stamp_ns_of(codec.decode(s.payload, self.state_type))
        assert stamp is not None  # a robot_state has a header
        deadline = time.monotonic() + self.timeout_s
        while stamp not in self._answered:
            sample = self._sub.try_recv()
            if sample is None:
                if time.monotonic() > deadline or should_stop():
                    self.unanswered.append(stamp)
                    return False
                time.sleep(0.0002)
                continue
            try:
                answer = codec.decode(sample.payload.to_bytes(), self.ANSWER.type)
            except MmpcError:
                continue
            self._answered.add(codec.time_to_ns(answer.state_stamp))
        return True

    def close(self) -> None:
        self._sub.undeclare()


def replay(session, path: Path, *, rate: float | None = 1.0, topic_names: Iterable[str] | None = None,
           loop: bool = False, robot: str | None = None, keep_order: bool = False,
           lockstep: LockstepGate | None = None, should_stop: Callable[[], bool] = lambda: False,
           pacer: Pacer | None = None, on_sample: Callable[[RecordedSample], None] | None = None) -> ReplayStats:
    """Publish the samples of ``path`` on ``session``; returns what was sent.

    ``lockstep``: no pacing; after each state sample, wait for its answer (see LockstepGate).
    """
    wanted = topic_filter(topic_names)
    pacer = pacer or Pacer(None if lockstep is not None else rate)
    pubs = _Publishers(session, robot, keep_order)
    stats = ReplayStats()
    t0 = time.monotonic()
    try:
        while not should_stop():
            pacer.restart()
            n_before = stats.published
            for s in _samples(path, wanted):
                pacer.wait(s.log_time_ns, should_stop)
                if should_stop():
                    break
                pubs.put(s)
                if lockstep is not None and lockstep.gates(s):
                    lockstep.wait(s, should_stop)
                stats.published += 1
                stats.by_topic[s.topic] = stats.by_topic.get(s.topic, 0) + 1
                if stats.published % 64 == 0:
                    pubs.serve()
                if on_sample is not None:
                    on_sample(s)
            stats.loops += 1
            pubs.serve()
            if not loop or stats.published == n_before:
                break
    finally:
        stats.wall_s = time.monotonic() - t0
        pubs.close()
    return stats


def _samples(path: Path, wanted: set[str] | None) -> Iterator[RecordedSample]:
    try:
        yield from read_samples(path, wanted)
    except MmpcError:
        raise
    except Exception as exc:  # noqa: BLE001 - a cut or foreign file
        raise ReplayError(f"{path}: cannot read the MCAP file ({exc}); try `mmpc recover {path}`") from None


# --------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="the MCAP log to play")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=float, default=1.0, help="speed factor on the recorded log times (default 1)")
    pace.add_argument("--max", action="store_true", help="as fast as possible")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics (/cmd, cmd or zenoh keys)")
    parser.add_argument("--loop", action="store_true", help="play again from the start at the end, until Ctrl-C")
    parser.add_argument("--robot", help="publish under mmpc/ROBOT/... instead of the recorded robot")
    parser.add_argument("--keep-order", action="store_true",
                        help="one priority for every key (data, blocking, batched): receivers get the recorded "
                             "order across topics too (default: the table's QoS; order kept per publisher)")
    parser.add_argument("--delay-s", type=float, default=0.5, help="wait this long after connecting (default 0.5 s)")
    parser.add_argument("--linger-s", type=float, default=0.5,
                        help="keep the session open this long after the last sample (default 0.5 s)")
    parser.add_argument("--lockstep", action="store_true",
                        help="after each robot_state, wait for the cmd answering it (Command.state_stamp = its "
                             "stamp), as the lockstep plant does; no pacing. Feeds a fresh planner exactly")
    parser.add_argument("--answer-timeout-s", type=float, default=10.0,
                        help="--lockstep: how long to wait for each answer before going on (default 10 s)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE.json5", help="zenoh config file used as the base")


def _recorded_robot(path: Path) -> str:
    """The robot of the file's first sample under ``mmpc/<robot>/``."""
    for s in _samples(path, None):
        try:
            return topics.split_key(s.key)[0]
        except ValueError:
            continue
    raise ReplayError(f"{path}: no sample under {topics.PREFIX}/<robot>/: give --robot")


def run(args: argparse.Namespace) -> int:
    import signal

    from mmpc.runtime.session import ZenohParams, open_session, session_params_from_args

    if not args.file.is_file():
        raise ReplayError(f"{args.file}: no such file")
    if not args.max and not args.rate > 0:
        raise ReplayError(f"--rate {args.rate}: expected a positive speed factor")
    if args.robot is not None:
        topics.check_robot_name(args.robot)
    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        params = session_params_from_args(ZenohParams(), connect=args.connect, config_file=args.zenoh_config)
        session = open_session(params, should_stop=lambda: stop["flag"])
        if session is None:
            return 0
        try:
            gate = None
            if args.lockstep:
                gate = LockstepGate(session, args.robot or _recorded_robot(args.file), args.answer_timeout_s)
            time.sleep(max(0.0, args.delay_s))
            stats = replay(session, args.file, rate=None if args.max else args.rate, topic_names=args.topics,
                           loop=args.loop, robot=args.robot, keep_order=args.keep_order, lockstep=gate,
                           should_stop=lambda: stop["flag"])
            time.sleep(max(0.0, args.linger_s))
            if gate is not None:
                gate.close()
                if gate.unanswered:
                    stamps = ", ".join(f"{t * 1e-9:.3f}" for t in gate.unanswered[:5])
                    print(f"mmpc replay: {len(gate.unanswered)} robot_state sample(s) got no cmd within "
                          f"{args.answer_timeout_s:g} s (stamps {stamps} s)", file=sys.stderr)
        finally:
            session.close()
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    rate = stats.published / stats.wall_s if stats.wall_s > 0 else 0.0
    print(f"replayed {stats.published} samples from {args.file} in {stats.wall_s:.3f} s ({rate:.0f} samples/s, "
          f"{stats.loops} pass{'es' if stats.loops != 1 else ''})")
    return 0
