"""Small nodes for the runtime's own tests and ``mmpc bench --transport``.

- ``talker``: publishes numbered Commands on ``bench/ping`` (``joint_velocities[0]`` = the
  message's index, 0, 1, 2, ...); can skip indices to simulate loss.
- ``echo``: receives ``bench/ping``, checks that indices arrive in order, answers each on
  ``bench/pong``, and emits ``echo_done received=N lost=L out_of_order=K`` after ``expect``.
- ``misbehave``: prints lines, emits an event, exits with a code (or dies from a signal)
  after a time, can ignore SIGINT / SIGTERM, and can linger in its shutdown with the default
  signal handlers, as a Python process does while it finalises (for the launcher's
  escalation, restart and exit-code tests).
"""
from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass, field
from typing import Literal

from mmpc.model import frames
from mmpc.msgs import codec
from mmpc.runtime.node import Node


@dataclass
class TalkerParams:
    count: int = 0  # messages to send; 0 = until stopped
    rate_hz: float = 100.0  # ticks per second (wall clock)
    burst: int = 1  # messages sent at each tick
    skip: list[int] = field(default_factory=list)  # indices not sent (their sequence numbers are used up)
    start_delay_s: float = 0.0  # wait this long after start before sending
    exit_when_done: bool = False  # stop the node (exit 0) once `count` are sent
    done_event: str = "talker_done"  # emitted once `count` are sent


class Talker(Node):
    kind = "talker"
    Params = TalkerParams

    def setup(self) -> None:
        self.out = self.publish("bench/ping")
        self.index = 0  # of the next message
        self.done = False
        self.skip = set(self.params.skip)
        self.ticks_to_wait = int(round(self.params.start_delay_s * self.params.rate_hz))
        self.every(1.0 / self.params.rate_hz, self.tick, wall=True)

    def tick(self, now_ns: int) -> None:
        if self.done:
            return
        if self.ticks_to_wait > 0:
            self.ticks_to_wait -= 1
            return
        for _ in range(self.params.burst):
            if self.index in self.skip:
                self.out.sequence_number += 1  # the sample is "lost": its number is used up
            else:
                msg = codec.new("mmpc_msgs/msg/Command", header=codec.header(now_ns, frames.BASE_FRAME),
                                state_stamp=codec.ns_to_time(self.index),
                                joint_velocities=[float(self.index)] + [0.0] * 6)
                self.out.put(msg)
            self.index += 1
            if self.params.count and self.index >= self.params.count:
                self.done = True
                self.emit_event(self.params.done_event, f"sent={self.index - len(self.skip)}")
                if self.params.exit_when_done:
                    self.request_stop(0)
                return


@dataclass
class EchoParams:
    depth: int = 1000  # samples held for bench/ping
    overflow: Literal["block", "drop_oldest"] = "block"
    answer: bool = True  # republish each ping on bench/pong
    expect: int = 0  # emit echo_done after this many indices (received + lost); 0 = never
    exit_when_done: bool = False
    wake: bool = True  # arrivals wake the loop at once (False: pulled every poll_s)


class Echo(Node):
    kind = "echo"
    Params = EchoParams

    def setup(self) -> None:
        self.pong = self.publish("bench/pong") if self.params.answer else None
        self.ping = self.subscribe("bench/ping", depth=self.params.depth, overflow=self.params.overflow,
                                   on_message=self.on_ping, wake=self.params.wake)
        self.received = 0
        self.out_of_order = 0
        self.last_index = -1
        self.done = False

    def on_ping(self, rx) -> None:
        if self.pong is not None:
            self.pong.put(rx.msg)
        index = int(rx.msg.joint_velocities[0])
        self.received += 1
        if index <= self.last_index:
            self.out_of_order += 1
        self.last_index = max(self.last_index, index)
        lost = self.ping.checker.loss.lost
        if self.params.expect and not self.done and self.received + lost >= self.params.expect:
            self.done = True
            self.emit_event("echo_done", f"received={self.received} lost={lost} out_of_order={self.out_of_order} "
                                         f"last_index={self.last_index}")
            if self.params.exit_when_done:
                self.request_stop(0)


@dataclass
class MisbehaveParams:
    lines: list[str] = field(default_factory=list)  # printed on stdout at start, one per line
    ignore_sigint: bool = False
    ignore_sigterm: bool = False
    exit_after_s: float | None = None  # stop by itself after this long (wall clock)
    exit_code: int = 0  # the exit code when it stops by itself
    exit_signal: str | None = None  # instead: die from this signal (e.g. "SIGINT") after exit_after_s
    linger_s: float = 0.0  # after its loop ends: print "lingering", then this long with SIG_DFL handlers
    event_after_s: float | None = None  # emit `event` after this long
    event: str = "converged"


class Misbehave(Node):
    kind = "misbehave"
    Params = MisbehaveParams

    def setup(self) -> None:
        p = self.params
        for line in p.lines:
            self.log(line)
        if p.exit_after_s is not None:
            self.every(p.exit_after_s, self._exit, wall=True)
        if p.event_after_s is not None:
            self.every(p.event_after_s, lambda now: self.emit_event(p.event, f"from {self.name}"), wall=True)

    def _exit(self, now_ns: int) -> None:
        if self.params.exit_signal is None:
            self.request_stop(self.params.exit_code)
            return
        sig = signal.Signals[self.params.exit_signal]
        signal.signal(sig, signal.SIG_DFL)
        os.kill(os.getpid(), sig)  # dies from it, on its own

    def on_stop(self) -> None:
        if self.params.linger_s > 0:
            # what the interpreter does as it finalises: the default handlers are back
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            self.log("lingering")
            time.sleep(self.params.linger_s)

    def on_start(self) -> None:
        if self.params.ignore_sigint:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        if self.params.ignore_sigterm:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
