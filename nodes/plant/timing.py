"""The plant's two timing modes as loops over an abstract transport (testable without zenoh).

- **realtime**: physics is paced to the wall clock (``realtime_factor`` sim seconds per
  wall second); commands are applied at the first physics step after they arrive, so the
  planner's latency shows as it would on the robot. When the host cannot keep up, the loop
  steps as fast as it can and counts the lag (``realtime.max_lag_s``).
- **lockstep**: at each control instant k tau the plant publishes its measurements and waits
  for the command whose ``state_stamp`` is that instant, then runs the physics of one
  period as fast as it can. If none comes within ``lockstep_timeout_s`` of wall time
  (``lockstep_first_timeout_s`` at instant 0, while the planner starts up) it steps on
  under the zero-order hold and the watchdog, so a dead planner cannot hang the plant.
  Before instant 0 it waits (same first timeout) until ``PlantIO.ready()``: the nodes that
  must answer are up (their liveliness tokens, declared after their subscriptions), so the
  first sample is not published into the void.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Iterable, Protocol

from mmpc.plant.command import Command
from mmpc.plant.core import Outputs, PlantSim

__all__ = ["PlantIO", "LoopStats", "run_lockstep", "run_realtime"]


class PlantIO(Protocol):
    """What a timing loop needs from the node: publish samples, receive commands."""

    def publish(self, out: Outputs) -> None:
        """Send ``out``'s samples."""

    def ready(self) -> bool:
        """Lockstep: True once the nodes that answer the measurements are up."""

    def receive(self, timeout_s: float) -> Iterable[Command]:
        """Commands that arrived, waiting up to ``timeout_s`` of wall time for the first."""

    def idle(self) -> None:
        """Called between steps and while waiting (diagnostics, requests)."""


@dataclass
class LoopStats:
    """What the loop itself measured (diagnostics and the benchmark)."""

    periods: int = 0
    lockstep_timeouts: int = 0
    wait_wall_s: float = 0.0      # lockstep: wall time spent waiting for commands
    step_wall_s: float = 0.0      # wall time inside PlantSim.step (PyBullet + the plant's own work)
    publish_wall_s: float = 0.0   # wall time inside PlantIO.publish
    max_lag_s: float = 0.0        # realtime: how far simulation fell behind the wall clock

    def as_status(self) -> dict[str, float | int]:
        return {f"loop.{k}": v for k, v in self.__dict__.items()}


def _stop_time_reached(sim: PlantSim, stop_after_ns: int | None) -> bool:
    return stop_after_ns is not None and sim.t_ns >= stop_after_ns


def run_lockstep(sim: PlantSim, io: PlantIO, should_stop: Callable[[], bool],
                 stop_after_s: float | None = None, stats: LoopStats | None = None,
                 wall: Callable[[], float] = time.monotonic) -> LoopStats:
    """Lockstep until ``should_stop()`` or ``stop_after_s`` of simulation time.

    At each control instant the plant waits (up to ``lockstep_timeout_s``) for the command
    answering that instant's joint state, then steps one period; instants before the first
    base-pose fix is out (``fix_latency_s`` > 0) are not waited for: no estimate exists yet.
    """
    p, stats = sim.params, stats or LoopStats()
    stop_ns = None if stop_after_s is None else round(stop_after_s * 1e9)
    t_wait = wall()
    while not io.ready() and not should_stop() and wall() < t_wait + p.lockstep_first_timeout_s:
        io.receive(0.05)
        io.idle()
    stats.wait_wall_s += wall() - t_wait
    io.publish(sim.measure())
    while not should_stop() and not _stop_time_reached(sim, stop_ns):
        awaited = sim.t_ns
        t_wait = wall()
        deadline = t_wait + (p.lockstep_first_timeout_s if sim.n_steps == 0 else p.lockstep_timeout_s)
        # no state estimate can exist before the first pose fix is out (fix_latency_s > 0 delays
        # it past the first instants): nothing answers those, so they are not waited for
        answered = sim.fixes_published == 0
        while not answered and not should_stop():
            now = wall()
            if now >= deadline:
                stats.lockstep_timeouts += 1
                break
            for cmd in io.receive(min(0.05, deadline - now)):
                answered = sim.submit(cmd, awaited_state_ns=awaited) is None or answered
            io.idle()
        stats.wait_wall_s += wall() - t_wait
        if should_stop():
            break
        for _ in range(p.steps_per_period):
            _step_and_publish(sim, io, stats, wall)
        stats.periods += 1
        io.idle()
    return stats


def _step_and_publish(sim: PlantSim, io: PlantIO, stats: LoopStats, wall: Callable[[], float]) -> None:
    """One physics step and its publications, with the time each took added to ``stats``."""
    t0 = wall()
    out = sim.step()
    t1 = wall()
    io.publish(out)
    stats.step_wall_s += t1 - t0
    stats.publish_wall_s += wall() - t1


def run_realtime(sim: PlantSim, io: PlantIO, should_stop: Callable[[], bool],
                 stop_after_s: float | None = None, stats: LoopStats | None = None,
                 wall: Callable[[], float] = time.monotonic) -> LoopStats:
    """Physics paced to the wall clock until ``should_stop()`` or ``stop_after_s`` sim seconds."""
    p, stats = sim.params, stats or LoopStats()
    stop_ns = None if stop_after_s is None else round(stop_after_s * 1e9)
    wall_per_step_s = sim.dt_s / p.realtime_factor
    t_start = wall()
    io.publish(sim.measure())
    while not should_stop() and not _stop_time_reached(sim, stop_ns):
        due_at = t_start + (sim.n_steps + 1) * wall_per_step_s
        for cmd in io.receive(max(0.0, due_at - wall())):
            sim.submit(cmd)
        if wall() < due_at:
            continue  # woken by a command: wait for the rest of the step
        stats.max_lag_s = max(stats.max_lag_s, (wall() - due_at) * p.realtime_factor)
        _step_and_publish(sim, io, stats, wall)
        if sim.at_control_instant:
            stats.periods += 1
        io.idle()
    return stats


def wall_epoch_ns(realtime: bool) -> int:
    """Offset from simulation time to wire stamps: 0 in lockstep, the wall clock now in realtime."""
    return time.time_ns() if realtime else 0
