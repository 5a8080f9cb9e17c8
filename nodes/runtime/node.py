"""The node base: declare subscriptions, publications, timers and parameters; the runtime runs them.

A node is a subclass of :class:`Node` with a ``Params`` dataclass and a ``setup()`` that
declares everything in one place::

    @dataclass
    class EchoParams:
        depth: int = 100  # samples held for bench/ping

    class Echo(Node):
        kind = "echo"
        Params = EchoParams

        def setup(self):
            self.pong = self.publish("bench/pong")
            self.subscribe("bench/ping", depth=self.params.depth, on_message=self.on_ping)
            self.every(1.0, self.tick)

        def on_ping(self, rx):        # rx: mmpc.runtime.inputs.Received (rx.msg is the message)
            self.pong.put(rx.msg)

The runtime (:meth:`Node.run`) opens the session, calls ``setup()`` then ``on_start()``,
declares the liveliness token ``mmpc/<robot>/@node/<instance>``, and loops in this one
thread: it pulls every subscription that has an ``on_message`` handler, answers queries of
latched topics, fires due timers, publishes ``diagnostics`` (1 Hz, and at once on a new
problem), and when idle sleeps on a doorbell event that every subscription rings on arrival
(at most ``poll_s``, or until the next wall-clock timer). Bad samples are counted and dropped; an exception
in a handler is reported on diagnostics and the node goes on. SIGINT/SIGTERM end the loop;
the session is closed explicitly and ``run()`` returns 0.

On the ``ros2`` wire (``NodeContext.wire``, ``mmpc.msgs.layout``) the node is also a ROS 2
node for rmw_zenoh: its instance name in namespace ``/<robot>``, with the liveliness token
``@ros2_lv/<domain>/<zid>/0/0/NN/%/%<robot>/<instance>`` from the start of set-up, and one
``MP`` / ``MS`` token per publication and subscription (entity ids 1, 2, ... in declaration
order, the topic's QoS as rmw_zenoh encodes it), so that ``ros2 node list`` and ``ros2 topic
list`` see it.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Literal

import zenoh

from mmpc.msgs import codec, ros2, topics
from mmpc.msgs.layout import Layout, Wire
from mmpc.errors import ConfigError
from mmpc.runtime import diagnostics as diag
from mmpc.runtime import registry
from mmpc.runtime.clock import Clock, SimClock, WallClock
from mmpc.runtime.inputs import Received
from mmpc.runtime.session import ZenohParams, open_session
from mmpc.runtime.wire import Inbox, Outbox, Overflow

Timing = Literal["realtime", "lockstep"]


@dataclass
class NodeContext:
    """What every node instance receives besides its own parameters (from the launch file or CLI)."""

    instance: str  # this instance's name, unique per robot (e.g. "plant")
    kind: str = ""  # the registry name of the node type (e.g. "plant")
    robot: str = topics.DEFAULT_ROBOT
    timing: Timing = "realtime"  # realtime: wall clock; lockstep: the `clock` topic is "now"
    wire: Wire = "mmpc"  # key layout: mmpc | ros2 (rmw_zenoh's keys and liveliness tokens)
    domain_id: int = 0  # ROS_DOMAIN_ID on the ros2 wire
    seed: int = 0
    scenario: dict | None = None  # the launch file's resolved scenario (None when not given)
    zenoh: ZenohParams = field(default_factory=ZenohParams)
    poll_s: float = 0.005  # longest idle sleep of the loop, s (arrivals and wall timers wake it sooner)
    diagnostics_period_s: float = 1.0


@dataclass
class NoParams:
    """A node without parameters."""


class _Interrupted(BaseException):
    """Raised by the signal handler while the node is still setting up."""


class Timer:
    """A periodic callback on the node's clock (or the wall clock); missed ticks are skipped."""

    def __init__(self, period_s: float, callback: Callable[[int], Any], clock: Clock) -> None:
        if not period_s > 0:
            raise ValueError(f"timer period must be > 0 s, got {period_s}")
        self.period_ns = int(round(period_s * 1e9))
        self.callback = callback
        self.clock = clock
        self.next_ns: int | None = None
        self.fired = 0
        self.skipped = 0  # ticks missed because the loop was late by more than a period

    def due(self, now_ns: int | None) -> bool:
        if now_ns is None:
            return False
        if self.next_ns is None:
            self.next_ns = now_ns + self.period_ns
            return False
        if now_ns < self.next_ns:
            return False
        late = (now_ns - self.next_ns) // self.period_ns
        self.skipped += late
        self.next_ns += (late + 1) * self.period_ns
        self.fired += 1
        return True


class Node:
    """Base of every mmpc node process. Subclass, set ``kind`` and ``Params``, write ``setup()``."""

    kind: ClassVar[str] = ""
    Params: ClassVar[type] = NoParams

    def __init__(self, params: Any, ctx: NodeContext) -> None:
        self.params = params
        self.ctx = ctx
        self.name = ctx.instance
        self.robot = topics.check_robot_name(ctx.robot)
        self.layout = Layout(ctx.wire, self.robot, ctx.domain_id)
        self._ros_tokens: list = []  # rmw_zenoh liveliness tokens (ros2 wire)
        self._ros_entities = 0  # entity ids given so far (the node is 0)
        self.session: zenoh.Session | None = None
        self.clock: Clock = WallClock()
        self._wall = WallClock()
        self._inboxes: list[Inbox] = []
        self._handlers: list[tuple[Inbox, Callable[[Received], Any]]] = []
        self._outboxes: list[Outbox] = []
        self._timers: list[Timer] = []
        self._statuses: dict[str, diag.Status] = {}
        self._status_changed = False
        self._errors: dict[str, int] = {}
        self._stop = False
        self._phase = "init"
        self._exit_code = 0
        self._problems_seen = 0
        self._last_diag = 0.0
        self._events: Outbox | None = None
        self._diagnostics: Outbox | None = None
        self._wake = threading.Event()  # rung by every subscription with wake=True
        self._clock_inbox: Inbox | None = None  # lockstep: the `clock` subscription of make_clock()
        parent = os.environ.get("MMPC_PARENT_PID", "")
        self._parent_pid = int(parent) if parent.isdigit() else None
        self._last_parent_check = 0.0

    # ------------------------------------------------------------------ hooks for subclasses
    def setup(self) -> None:
        """Declare subscriptions, publications and timers (the session is open)."""

    def on_start(self) -> None:
        """Called once after setup, before the liveliness token and the loop."""

    def on_stop(self) -> None:
        """Called once when the loop ends, before the session closes (publish last words here)."""

    def make_clock(self) -> Clock:
        """The node's "now": wall clock in realtime, the ``clock`` topic in lockstep. Override
        to own the clock (the plant)."""
        if self.ctx.timing == "lockstep":
            sim = SimClock()
            # the runtime's own subscription (every node on the default clock), not held to the node's declaration
            self._clock_inbox = self._subscribe("clock", depth=4, overflow="drop_oldest", check_stamps=True, wake=True,
                                                max_future_s=None, on_message=lambda rx: sim.observe(rx.stamp_ns))
            return sim
        return WallClock()

    # ------------------------------------------------------------------ declarations
    def subscribe(self, topic: str, *, depth: int = 16, overflow: Overflow = "drop_oldest",
                  on_message: Callable[[Received], Any] | None = None, check_stamps: bool = True,
                  wake: bool = True, max_future_s: float | None = None) -> Inbox:
        """Subscribe to a topic of the table.

        With ``on_message`` the loop calls it for each accepted sample; without, the node pulls
        (``inbox.latest()``, ``inbox.drain()``, ``inbox.try_recv()``) when it wants to.
        ``wake=False``: arrivals do not wake the loop (high-rate streams pulled by a timer,
        e.g. a logger; they wait at most ``poll_s``).
        ``max_future_s``: refuse samples whose data stamp is further than that ahead of the
        node's clock (``stamp_future``; not while the clock is unknown), for topics stamped on
        the node's time base (the plant's measurements): such a stamp would otherwise become
        its publisher's "last stamp" and every real sample after it ``stamp_backwards``.
        """
        self._check_declared(topic, "subscribes")
        return self._subscribe(topic, depth=depth, overflow=overflow, on_message=on_message, check_stamps=check_stamps,
                               wake=wake, max_future_s=max_future_s)

    def _subscribe(self, topic: str, *, depth: int, overflow: Overflow, on_message: Callable[[Received], Any] | None,
                   check_stamps: bool, wake: bool, max_future_s: float | None) -> Inbox:
        inbox = Inbox(self._session(), topic, self.robot, depth=depth, overflow=overflow, check_stamps=check_stamps,
                      wake=self._wake if wake else None, max_future_s=max_future_s,
                      now_ns=None if max_future_s is None else self._clock_now_for_checks, layout=self.layout)
        self._inboxes.append(inbox)
        self._declare_ros_endpoint(ros2.ENTITY_SUBSCRIPTION, inbox.topic)
        if on_message is not None:
            self._handlers.append((inbox, on_message))
        return inbox

    def publish(self, topic: str) -> Outbox:
        """A publisher of a topic of the table (``outbox.put(msg)``)."""
        if topic not in registry.EVERY_NODE_PUBLISHES:
            self._check_declared(topic, "publishes")
        out = Outbox(self._session(), topic, self.robot, layout=self.layout)
        self._outboxes.append(out)
        self._declare_ros_endpoint(ros2.ENTITY_PUBLISHER, out.topic)
        return out

    def _check_declared(self, topic: str, what: str) -> None:
        """A registered node type uses only the topics its registry entry declares (the checked graph)."""
        spec = registry.NODES.get(self.kind)
        if spec is None:  # a node class outside the registry (tests, examples): nothing declared to hold it to
            return
        declared = getattr(spec, what)
        if topic not in declared and registry.ALL_TOPICS not in declared:
            raise ConfigError(f"node type '{self.kind}' {what[:-1]}s '{topic}', which mmpc.runtime.registry does not "
                              f"declare for it (declared: {', '.join(declared) or 'none'}): add it there and to "
                              "msgs/topics.py")

    def declare_ros_subscription(self, topic: str) -> None:
        """On the ros2 wire, the ``MS`` token of a subscription the node makes by itself
        (e.g. the logger's one subscription to every key); nothing on the mmpc wire."""
        self._declare_ros_endpoint(ros2.ENTITY_SUBSCRIPTION, topics.topic(topic))

    def _declare_ros_endpoint(self, kind: str, topic: topics.Topic) -> None:
        if not self.layout.is_ros2:
            return
        if not self._ros_tokens:  # the node's own token first (rmw_zenoh: at rmw_create_node)
            self._ros_tokens.append(self._session().liveliness().declare_token(
                self.layout.ros2.node_token(self._zid(), 0, self.name)))
        self._ros_entities += 1
        self._ros_tokens.append(self._session().liveliness().declare_token(
            self.layout.ros2.endpoint_token(self._zid(), 0, self._ros_entities, kind, self.name, topic)))

    def _zid(self) -> str:
        return str(self._session().info.zid())

    def every(self, period_s: float, callback: Callable[[int], Any], *, wall: bool = False) -> Timer:
        """Call ``callback(now_ns)`` every ``period_s`` of the node's clock (or of wall time)."""
        timer = Timer(period_s, callback, self._wall if wall else self.clock)
        self._timers.append(timer)
        return timer

    # ------------------------------------------------------------------ services
    def now_ns(self) -> int | None:
        """The node's current time (None in lockstep before the first ``clock`` sample)."""
        return self.clock.now_ns()

    def _clock_now_for_checks(self) -> int | None:
        """``now_ns()`` after every ``clock`` sample waiting (lockstep): a publisher sends an
        instant's clock before its measurements, but the loop may pull a batch of measurements
        after it last pulled the clock; compared with that older clock they would look ahead."""
        if self._clock_inbox is not None and isinstance(self.clock, SimClock):
            for rx in self._clock_inbox.drain():
                self.clock.observe(rx.stamp_ns)
        return self.clock.now_ns()

    def emit_event(self, event: str, detail: str = "") -> None:
        """Publish ``"<event> <detail>"`` on ``events`` (e.g. ``emit_event("converged", "t=42 s")``)."""
        if not event or any(c.isspace() for c in event):
            raise ValueError(f"event name must be one word, got {event!r}")
        text = f"{event} {detail}".strip()
        if self._events is not None:
            self._events.put(codec.new("std_msgs/msg/String", data=text))

    def report(self, what: str, level: int, message: str, values: dict | None = None) -> None:
        """Set the node's own status ``<instance>: <what>`` (levels: mmpc.runtime.diagnostics.OK/WARN/ERROR).

        A change of level is published at once; the status is repeated every diagnostics period.
        """
        old = self._statuses.get(what)
        self._statuses[what] = diag.Status(level, message, dict(values or {}))
        if old is None or old.level != level:
            self._status_changed = True

    def wait_for(self, inbox: Inbox, timeout_s: float,
                 predicate: Callable[[Received], bool] | None = None) -> Received | None:
        """Block up to ``timeout_s`` (wall) for the next accepted sample of ``inbox`` matching
        ``predicate`` (others are dropped); meanwhile latched queries and diagnostics are served
        (other handlers and timers are not). None on timeout or when the node is stopping.

        For a node that must wait inside a step, e.g. the lockstep plant waiting for the
        command that answers the state it just published.
        """
        deadline = time.monotonic() + timeout_s
        while not self._stop:
            rx = inbox.try_recv()
            if rx is not None:
                if predicate is None or predicate(rx):
                    return rx
                continue
            for out in self._outboxes:
                out.serve_queries()
            self._diagnostics_tick()
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._wake.wait(min(self.ctx.poll_s, left))
            self._wake.clear()
        return None

    def request_stop(self, exit_code: int = 0) -> None:
        """End the loop after the current callback; ``run()`` returns ``exit_code``."""
        self._exit_code = exit_code
        self._stop = True

    @property
    def stopping(self) -> bool:
        return self._stop

    def log(self, text: str) -> None:
        """One line on stdout (the launcher prefixes it with ``[instance]``)."""
        print(text, flush=True)

    # ------------------------------------------------------------------ the runtime
    def run(self) -> int:
        """Open the session, set up, loop until stopped, close. Returns the exit code."""
        main = threading.current_thread() is threading.main_thread()  # tests may run a node in a thread
        previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
        try:
            self.session = open_session(self.ctx.zenoh, should_stop=lambda: self._stop)
            if self.session is None:
                return 0
            try:
                return self._run_open()
            finally:
                self._phase = "closing"
                self.session.close()
        except _Interrupted:
            return 0
        finally:
            for s, h in previous.items():
                signal.signal(s, h)

    def _run_open(self) -> int:
        self._phase = "setup"
        self._events = self.publish("events")
        self._diagnostics = self.publish("diagnostics")
        self.clock = self.make_clock()
        self.setup()
        self.on_start()
        token = self._session().liveliness().declare_token(topics.node_token_key(self.name, self.robot))
        self._phase = "loop"
        if self._stop:  # a signal arrived during setup's last bytecodes
            return self._finish(token)
        try:
            self._loop()
        finally:
            self._finish(token)
        return self._exit_code

    def _finish(self, token) -> int:
        try:
            self.on_stop()
        except Exception as exc:
            self._handler_error("on_stop", exc)
        self._publish_diagnostics()
        token.undeclare()
        for t in reversed(self._ros_tokens):
            t.undeclare()
        return self._exit_code

    def _on_signal(self, signum, frame) -> None:
        self._stop = True
        if self._phase == "setup":
            raise _Interrupted()

    def _loop(self) -> None:
        self._last_diag = time.monotonic()
        self._publish_diagnostics()
        while not self._stop:
            busy = self.spin_once()
            if not busy and not self._stop:
                self._wake.wait(self._idle_timeout_s())
                self._wake.clear()

    def _idle_timeout_s(self) -> float:
        """How long the loop may sleep: poll_s, or less when a wall timer is due sooner."""
        timeout = self.ctx.poll_s
        now = time.time_ns()
        for t in self._timers:
            if t.clock.kind == "wall" and t.next_ns is not None:
                timeout = min(timeout, max(0.0, (t.next_ns - now) / 1e9))
        return timeout

    def spin_once(self) -> bool:
        """One pass of the loop: handlers, latched queries, timers, diagnostics. True if it did work."""
        busy = False
        for inbox, handler in self._handlers:
            for _ in range(inbox.depth):
                rx = inbox.try_recv()
                if rx is None:
                    break
                busy = True
                self._call(handler, rx)
                if self._stop:
                    return True
        for out in self._outboxes:
            if out.serve_queries():
                busy = True
        for timer in self._timers:
            if timer.due(timer.clock.now_ns()):
                busy = True
                self._call(timer.callback, timer.clock.now_ns())
                if self._stop:
                    return True
        self._diagnostics_tick()
        return busy

    def _call(self, fn: Callable, arg: Any) -> None:
        try:
            fn(arg)
        except Exception as exc:  # degrade, don't crash: report and go on
            self._handler_error(getattr(fn, "__name__", repr(fn)), exc)

    def _handler_error(self, where: str, exc: Exception) -> None:
        key = f"{where}: {type(exc).__name__}"
        first = key not in self._errors
        self._errors[key] = self._errors.get(key, 0) + 1
        if first:
            print(f"{self.name}: {where} raised {type(exc).__name__}: {exc}", file=sys.stderr)
            traceback.print_exc(file=sys.stderr)
        self.report("handlers", diag.ERROR, f"{where} raised {type(exc).__name__}: {exc}",
                    {k: n for k, n in self._errors.items()})

    def _diagnostics_tick(self) -> None:
        now = time.monotonic()
        if now - self._last_parent_check >= 0.5:  # started by mmpc launch: do not outlive it
            self._last_parent_check = now
            if self._parent_pid is not None and os.getppid() != self._parent_pid:
                self.log(f"{self.name}: the launcher (pid {self._parent_pid}) is gone: stopping")
                self.request_stop(0)
        problems = sum(i.checker.problems for i in self._inboxes)
        urgent = (problems != self._problems_seen or self._status_changed) and now - self._last_diag >= 0.1
        if urgent or now - self._last_diag >= self.ctx.diagnostics_period_s:
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        if self._diagnostics is None:
            return
        problems = sum(i.checker.problems for i in self._inboxes)
        inputs = diag.inputs_status([i.checker for i in self._inboxes], problems != self._problems_seen)
        statuses = [diag.status_msg(f"{self.name}: inputs", inputs, self.robot)]
        statuses += [diag.status_msg(f"{self.name}: {what}", st, self.robot) for what, st in self._statuses.items()]
        # stamped on the node's clock (0 until a lockstep node has seen `clock`), never backwards
        self._diagnostics.put(diag.array_msg(self.clock.now_ns() or 0, statuses))
        self._problems_seen = problems
        self._status_changed = False
        self._last_diag = time.monotonic()

    def _session(self) -> zenoh.Session:
        if self.session is None:
            raise RuntimeError("declare subscriptions and publications in setup() (the session opens in run())")
        return self.session
