"""The ``obstacles`` topic at the planner and the plant: a new set reaches the NMPC and the plant's
bodies; a malformed one, or one that overlaps the robot, is refused and the set in use kept.

Each node runs in a thread of this process (the real node class, a real router and zenoh); what
is recorded is what it hands on: the planner's ``Nmpc.set_obstacles`` is a recording fake
controller, the plant's ``PlantSim.set_obstacles`` a recorder wrapped around the real body.
"""
from __future__ import annotations

import subprocess
import threading
import time

import numpy as np
import pytest

from mmpc.errors import ConfigError
from mmpc.model.obstacles import MAX_OBSTACLES, parse_obstacles
from mmpc.model.pose import vec9
from mmpc.model.robot import cached_robot
from mmpc.model.scenarios import load_scenarios
from mmpc.msgs import codec
from mmpc.msgs.obstacles import markers_msg, obstacles_from_markers
from mmpc.paths import LAUNCH_DIR
from mmpc.runtime.processes import mmpc_command
from mmpc.runtime import diagnostics as diag
from mmpc.runtime.node import NodeContext
from mmpc.runtime.session import ZenohParams
from mmpc.runtime.testing import RouterProcess, TestSession, diagnostics_values

pytestmark = pytest.mark.slow

S1 = load_scenarios()[1]   # base at x = 1.87 m facing +x, tool level at [2, 0, 1.42]
TABLE = {"name": "table", "kind": "box", "center_world_m": [2.85, 0.0, 0.36], "size_m": [0.5, 1.4, 0.72]}
PILLAR = parse_obstacles([{"name": "pillar", "kind": "cylinder", "center_world_m": [0.9, 2.0, 1.0],
                           "size_m": [0.15, 2.0]}])
LAMP = parse_obstacles([{"name": "lamp", "kind": "sphere", "center_world_m": [2.0, 0.0, 1.45], "size_m": [0.05]}])


class RecordingController:
    """The planner's NMPC as far as obstacles go: ``set_obstacles`` per the OCP's contract."""

    def __init__(self) -> None:
        self.sets: list[tuple] = []

    def set_obstacles(self, obstacles) -> None:
        obstacles = tuple(obstacles)
        if len(obstacles) > MAX_OBSTACLES:
            raise ConfigError(f"at most {MAX_OBSTACLES} obstacles")
        self.sets.append(obstacles)

    def solve(self, measured, reference):  # never reached: the states sent here are stale
        raise AssertionError("no solve expected in this test")


@pytest.fixture
def router(tmp_path):
    r = RouterProcess.start(log_path=tmp_path / "router.log")
    yield r
    r.stop()


def run_node(node, session: TestSession):
    thread = threading.Thread(target=node.run, daemon=True)
    thread.start()
    session.wait_for_node(node.name, timeout=60)
    return thread


def stop_node(node, thread) -> None:
    node.request_stop()
    thread.join(20)
    assert not thread.is_alive()


def stale_state(base_pose, q):
    """A RobotState 10 s old: stored as the latest state, never acted on."""
    robot = cached_robot("paper")
    p, R = robot.fk_world_ee(base_pose, q)
    return codec.new("mmpc_msgs/msg/RobotState", header=codec.header(time.time_ns() - 10 * 10**9, "odom"),
                     base_pose=np.asarray(base_pose, float), base_covariance=np.eye(3).reshape(9) * 1e-6,
                     q=np.asarray(q, float), qdot=np.zeros(7), p_world_ee=p, theta_world_ee=vec9(R))


def status(session: TestSession, name: str, level: int, timeout: float = 10.0):
    return session.wait_for_diagnostics(lambda st: st.name == name and st.level == level, timeout)


def test_the_planner_takes_a_new_set_and_refuses_a_bad_one(router, monkeypatch, tmp_path):
    from mmpc.planner import node as planner_node
    from mmpc.planner.core import PlannerCore
    from mmpc.planner.params import PlannerParams

    fake = RecordingController()
    monkeypatch.setattr(planner_node, "PlannerCore", lambda p, **kw: PlannerCore(p, controller=fake, **kw))
    params = PlannerParams(obstacles=(TABLE,), goal=None)
    ctx = NodeContext(instance="planner", kind="planner", timing="realtime",
                      zenoh=ZenohParams(connect=[router.endpoint]))
    node = planner_node.PlannerNode(params, ctx)
    with TestSession(router.endpoint) as s:
        for t in ("events", "obstacles/active", "diagnostics"):
            s.subscribe(t)
        thread = run_node(node, s)
        try:
            # the launch file's set: in the NMPC from the start, published latched for viewers
            assert fake.sets == [parse_obstacles([TABLE])]
            active = s.wait_for("obstacles/active", 10)
            assert obstacles_from_markers(active.msg) == parse_obstacles([TABLE])
            with TestSession(router.endpoint) as late:   # latched: a viewer that comes later gets it too
                assert obstacles_from_markers(late.wait_for("obstacles/active", 10).msg) == parse_obstacles([TABLE])

            s.publish("robot_state", stale_state(S1.initial_base_pose, S1.initial_q))   # where the robot is
            status(s, "planner: state", diag.WARN)

            # a set overlapping the robot where it is: refused, the table kept
            s.publish("obstacles", markers_msg(LAMP))
            ev = s.wait_for_event("obstacles_rejected", 10)
            assert ev.msg.data.startswith("obstacles_rejected planner: obstacles: obstacle 'lamp' overlaps the robot")
            assert "still avoiding table (box)" in ev.msg.data
            st = status(s, "planner: obstacles", diag.WARN)
            assert "lamp" in st.message
            # malformed: a marker type that is no obstacle
            bad = markers_msg(PILLAR)
            bad.markers[1].type = 7
            s.publish("obstacles", bad)
            assert "marker type 7" in s.wait_for_event("obstacles_rejected", 10).msg.data
            # NaN: dropped by the runtime's input checks before the planner sees it, counted
            nan = markers_msg(PILLAR)
            nan.markers[1].scale.x = float("nan")
            s.publish("obstacles", nan)
            st = s.wait_for_diagnostics(lambda st: st.name == "planner: inputs"
                                        and diagnostics_values(st).get("obstacles/non_finite") == "1", 10)
            assert fake.sets == [parse_obstacles([TABLE])]

            # a good set: to the NMPC for the next solve, published, announced
            s.publish("obstacles", markers_msg(PILLAR))
            assert s.wait_for_event("obstacles", 10).msg.data == "obstacles planner: pillar (cylinder)"
            assert fake.sets[-1] == PILLAR and len(fake.sets) == 2
            assert obstacles_from_markers(s.wait_for("obstacles/active", 10).msg) == PILLAR
            status(s, "planner: obstacles", diag.OK)
            # and the empty set clears it
            s.publish("obstacles", markers_msg(()))
            s.wait_for_event("obstacles", 10)
            assert fake.sets[-1] == ()

            # the same through `mmpc obstacles FILE.yaml`: the planner's answer, the exit code
            good, bad = tmp_path / "good.yaml", tmp_path / "bad.yaml"
            good.write_text("obstacles:\n  - {name: crate, kind: box, center_world_m: [1, 3, 0.3], size_m: [0.4, 0.4, 0.6]}\n")
            bad.write_text("obstacles:\n  - {name: lamp, kind: sphere, center_world_m: [2.0, 0.0, 1.45], size_m: 0.05}\n")
            cli = lambda f: subprocess.run(mmpc_command("obstacles", str(f), "--connect", router.endpoint,  # noqa: E731
                                                        "--expect", "planner"), capture_output=True, text=True,
                                           timeout=60)
            done = cli(good)
            assert done.returncode == 0 and "planner: accepted: crate (box)" in done.stdout, done.stdout + done.stderr
            assert fake.sets[-1] == parse_obstacles([{"name": "crate", "kind": "box", "center_world_m": [1, 3, 0.3],
                                                      "size_m": [0.4, 0.4, 0.6]}])
            done = cli(bad)
            assert done.returncode == 1 and "planner: REFUSED: obstacles: obstacle 'lamp'" in done.stdout, done.stdout
        finally:
            stop_node(node, thread)


def test_mmpc_obstacles_checks_a_file_without_a_network(tmp_path):
    f = tmp_path / "o.yaml"
    f.write_text("obstacles:\n  - {name: b, kind: sphere, center_world_m: [0, 0, 1], size_m: -1}\n")
    done = subprocess.run(mmpc_command("obstacles", str(f), "--check"), capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and f"{f}: obstacles[b].size_m: expected sizes > 0" in done.stderr
    done = subprocess.run(mmpc_command("obstacles", str(LAUNCH_DIR / "obstacles_shelf.yaml"), "--check"),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == "obstacles: cabinet (box), board (box), back (box)"


def test_the_plant_replaces_its_bodies_and_refuses_a_set_in_the_robot(router, monkeypatch):
    from mmpc.plant import core as plant_core
    from mmpc.plant import node as plant_node
    from mmpc.plant.params import PlantParams

    calls: list[tuple] = []
    real = getattr(plant_core.PlantSim, "set_obstacles", None)

    def recording_set_obstacles(self, obstacles):
        calls.append(tuple(obstacles))
        if real is not None:
            real(self, obstacles)

    monkeypatch.setattr(plant_core.PlantSim, "set_obstacles", recording_set_obstacles, raising=False)
    ctx = NodeContext(instance="plant", kind="plant", timing="realtime", zenoh=ZenohParams(connect=[router.endpoint]),
                      scenario={"id": 1, "initial_base_pose": list(S1.initial_base_pose),
                                "initial_q": list(S1.initial_q)})
    node = plant_node.PlantNode(PlantParams(), ctx)
    with TestSession(router.endpoint) as s:
        for t in ("events", "diagnostics"):
            s.subscribe(t)
        thread = run_node(node, s)
        try:
            before = list(calls)
            s.publish("obstacles", markers_msg(LAMP))   # on the tool of the robot as it stands
            ev = s.wait_for_event("obstacles_rejected", 10)
            assert ev.msg.data.startswith("obstacles_rejected plant: obstacles: obstacle 'lamp' overlaps the robot")
            assert calls == before
            status(s, "plant: obstacles", diag.WARN)
            s.publish("obstacles", markers_msg(PILLAR))
            assert s.wait_for_event("obstacles", 10).msg.data == "obstacles plant: pillar (cylinder)"
            assert calls[-1] == PILLAR and len(calls) == len(before) + 1
            status(s, "plant: obstacles", diag.OK)
        finally:
            stop_node(node, thread)
