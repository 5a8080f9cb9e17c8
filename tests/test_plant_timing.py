"""The plant's timing loops with an in-process transport and a fake wall clock (no zenoh).

The fake clock advances only when the loop waits, so waiting, timeouts and re-sends are
checked as logic, never as speed.
"""
from __future__ import annotations

import numpy as np
import pytest

from mmpc.model.robot import cached_robot
from mmpc.plant.command import Command
from mmpc.plant.core import InitialState, PlantSim
from mmpc.plant.params import PlantParams
from mmpc.plant.timing import run_lockstep, run_realtime

START = InitialState(0.0, 0.0, 0.0, (0.0, 0.5, 0.0, 1.0, 0.0, 0.5, 0.0))


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class FakeIO:
    """A controller on the other side of the wire: answers each joint state after ``delay_s``."""

    def __init__(self, clock: FakeClock, delay_s: float | None, ready_after_s: float = 0.0) -> None:
        self.clock, self.delay_s, self.ready_after_s = clock, delay_s, ready_after_s
        self.pending: list[tuple[float, Command]] = []
        self.joint_states: list = []
        self.published_at: list[float] = []

    def ready(self) -> bool:
        return self.clock.now >= self.ready_after_s

    def publish(self, out) -> None:
        js = out.joint_state
        if js is None:
            return
        self.joint_states.append(js)
        self.published_at.append(self.clock.now)
        if self.delay_s is not None:
            qdot = tuple(0.3 * np.cos(js.position[:7]))
            self.pending.append((self.clock.now + self.delay_s,
                                 Command(js.stamp_ns, js.stamp_ns, (0.02, 0.0, 0.03), qdot)))

    def receive(self, timeout_s: float):
        if self.pending and self.pending[0][0] <= self.clock.now + timeout_s:
            t, cmd = self.pending.pop(0)
            self.clock.now = max(self.clock.now, t)
            return [cmd]
        self.clock.now += timeout_s
        return []

    def idle(self) -> None:
        pass


def lockstep(delay_s, periods=5, ready_after_s=0.0, **params):
    clock = FakeClock()
    io = FakeIO(clock, delay_s, ready_after_s)
    p = PlantParams(mode="lockstep", **params)
    with PlantSim(p, START, model=cached_robot("paper")) as sim:
        stats = run_lockstep(sim, io, lambda: False, stop_after_s=periods * p.tau_s, wall=clock)
        return sim.status(), stats, io


def stream(io):
    return [(js.stamp_ns, js.position.tobytes(), js.velocity.tobytes()) for js in io.joint_states]


def test_lockstep_applies_the_answer_of_every_instant():
    status, stats, io = lockstep(delay_s=0.01)
    assert stats.periods == 5 and stats.lockstep_timeouts == 0
    assert status["commands.accepted"] == 5 and status["commands.rejected"] == 0
    assert [js.stamp_ns for js in io.joint_states] == [round(k * 0.15e9) for k in range(6)]


def test_lockstep_waits_for_a_slow_planner():
    fast = lockstep(delay_s=0.001)
    slow = lockstep(delay_s=4.5)  # < lockstep_timeout_s (5 s): the plant waits
    assert slow[1].lockstep_timeouts == 0
    assert slow[1].wait_wall_s == pytest.approx(5 * 4.5)
    # the result does not depend on how long the planner took
    assert stream(slow[2]) == stream(fast[2])


class EstimatorLikeIO(FakeIO):
    """Answers a joint state only once a base-pose fix has been published, as the estimator
    (and so the planner) can only then have a state."""

    def __init__(self, clock: FakeClock, delay_s: float) -> None:
        super().__init__(clock, delay_s)
        self.fix_seen = False

    def publish(self, out) -> None:
        self.fix_seen = self.fix_seen or bool(out.base_fixes)
        if out.joint_state is not None and not self.fix_seen:
            self.joint_states.append(out.joint_state)
            return
        super().publish(out)


def test_lockstep_does_not_wait_at_instants_before_the_first_fix_is_out():
    clock = FakeClock()
    io = EstimatorLikeIO(clock, delay_s=0.01)
    p = PlantParams(mode="lockstep", fix_latency_s=0.2)  # the fix of t = 0 leaves at 0.2 s
    with PlantSim(p, START, model=cached_robot("paper")) as sim:
        stats = run_lockstep(sim, io, lambda: False, stop_after_s=5 * p.tau_s, wall=clock)
        status = sim.status()
    # instants 0 and 0.15 s stepped at once (nothing could answer them), 0.3 s on answered
    assert stats.lockstep_timeouts == 0 and stats.wait_wall_s == pytest.approx(3 * 0.01)
    assert status["commands.accepted"] == 3 and status["commands.rejected"] == 0


def test_lockstep_publishes_instant_0_once_the_answering_nodes_are_up():
    status, stats, io = lockstep(delay_s=0.01, ready_after_s=7.0)
    assert io.published_at[0] >= 7.0
    assert stats.lockstep_timeouts == 0 and status["commands.accepted"] == 5


def test_lockstep_steps_on_after_the_timeout_and_the_watchdog_stops_the_robot():
    status, stats, io = lockstep(delay_s=None, periods=4, lockstep_timeout_s=1.0, lockstep_first_timeout_s=3.0)
    assert stats.lockstep_timeouts == 4
    assert stats.wait_wall_s == pytest.approx(3.0 + 3 * 1.0)  # first timeout, then the others
    assert status["commands.accepted"] == 0 and status["commands.none_yet"] is True
    assert len(io.joint_states) == 5


def test_lockstep_same_seed_same_stream():
    a, b = lockstep(delay_s=0.01, seed=5)[2], lockstep(delay_s=0.3, seed=5)[2]
    c = lockstep(delay_s=0.01, seed=6)[2]
    assert stream(a) == stream(b) and stream(a) != stream(c)


def test_realtime_paces_physics_to_the_clock():
    clock = FakeClock()
    io = FakeIO(clock, delay_s=0.05)
    p = PlantParams(mode="realtime")
    with PlantSim(p, START, model=cached_robot("paper")) as sim:
        stats = run_realtime(sim, io, lambda: False, stop_after_s=0.6, wall=clock)
        # each step is taken when the fake wall clock reaches its time (realtime factor 1)
        assert sim.t_ns == round(0.6e9)
        assert clock.now == pytest.approx(0.6, abs=sim.dt_s)
        assert stats.max_lag_s == pytest.approx(0.0, abs=1e-9)
        # commands answered 50 ms late are applied when they arrive (newer ones replace older)
        assert sim.status()["commands.accepted"] > 0
