"""Integration tests: the plant node as a real process, a test session beside it (tests/conftest.py).

Lockstep runs are driven by a scripted controller in the test session, so every figure is a
function of simulation time only; the realtime tests check what only realtime has
(pacing, commands applied on arrival, the watchdog on silence) with stamp-based checks.
"""
from __future__ import annotations

import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mmpc.model.mecanum import scale_to_wheel_limit
from mmpc.model.robot import cached_robot
from mmpc.msgs import codec, topics
from mmpc.plant.core import InitialState
from mmpc.plant.params import PlantParams
from mmpc.runtime.testing import diagnostics_values

pytestmark = pytest.mark.slow

START = {"initial_base_pose": [1.0, -0.5, 0.4], "initial_q": [0.0, 0.5, 0.0, 1.0, 0.0, 0.5, 0.0]}
TAU_S = 0.15
WATCHDOG_S = 2 * TAU_S
JOINT_STATE_RATE_HZ = PlantParams().joint_state_rate_hz


def command(state_stamp_ns: int, u=(0.0, 0.0, 0.0), qdot=(0.0,) * 7, stamp_ns: int | None = None):
    return codec.new("mmpc_msgs/msg/Command", header=codec.header(state_stamp_ns if stamp_ns is None else stamp_ns,
                                                                    "base_link"),
                     state_stamp=codec.ns_to_time(state_stamp_ns), base_twist=list(u), joint_velocities=list(qdot))


def arc(pose0, u, t_s):
    """Exact pose after t_s of the constant body twist u (eq. 1 integrated)."""
    x, y, yaw = pose0
    u1, u2, w = u
    y1 = yaw + w * t_s
    dx = (u1 * (math.sin(y1) - math.sin(yaw)) + u2 * (math.cos(y1) - math.cos(yaw))) / w
    dy = (-u1 * (math.cos(y1) - math.cos(yaw)) + u2 * (math.sin(y1) - math.sin(yaw))) / w
    return np.array([x + dx, y + dy, y1])


def yaw_of(pose_msg) -> float:
    q = pose_msg.pose.orientation
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y ** 2 + q.z ** 2))


def start_lockstep(start_node, test_session, seed=0, **params):
    """A lockstep plant that waits for the test's liveliness token ``ctl`` before instant 0."""
    for t in ("joint_states", "ground_truth/base_pose", "events", "diagnostics"):
        test_session.subscribe(t)
    token = test_session.session.liveliness().declare_token(topics.node_token_key("ctl", test_session.robot))
    node = start_node("plant", timing="lockstep", seed=seed,
                      params={**START, "lockstep_wait_for": ["ctl"], **params})
    return node, token


def script(test_session, phases):
    """Answer joint states in lockstep: ``phases`` is a list of (periods, u, qdot) or (periods, None) = silence.

    Returns the joint states received (one per control instant).
    """
    states = []
    for item in phases:
        n, u = item[0], item[1]
        for _ in range(n):
            js = test_session.wait_for("joint_states", timeout=20.0)
            states.append(js)
            if u is not None:
                test_session.publish("cmd", command(js.stamp_ns, u, item[2]))
    return states


def test_lockstep_motion_limits_and_watchdog(start_node, test_session):
    robot = cached_robot("paper")
    node, token = start_lockstep(start_node, test_session, lockstep_timeout_s=0.3,
                                 noise={"wheel_speed_rel_std": 0.0})
    u = np.array([0.03, -0.01, 0.05])
    qdot = np.array([0.2, 0.0, -0.3, 0.0, 0.0, 0.0, 0.1])
    u_big, qdot_big = np.array([0.5, 0.3, 0.0]), np.array([2.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0])

    # 1. lockstep waits: without an answer, no new instant is published
    js0 = test_session.wait_for("joint_states", timeout=20.0)
    assert js0.stamp_ns == 0
    time.sleep(1.0)  # < lockstep_first_timeout_s: the plant must still be waiting
    assert test_session.subscribe("joint_states").try_recv() is None
    test_session.publish("cmd", command(0, u, qdot))

    # 2. constant twist and joint speeds for 8 periods, 3. beyond the limits for 4, 4. silence for 4
    states = [js0] + script(test_session, [(8, u, qdot), (4, u_big, qdot_big), (4, None)])
    stamps = [js.stamp_ns for js in states]
    assert stamps == [round(k * TAU_S * 1e9) for k in range(len(states))]

    truth = {rx.stamp_ns: rx.msg for rx in test_session.subscribe("ground_truth/base_pose").drain()}
    # the base follows the exact arc of eq. (1); tolerance: the lag of the start from rest
    # under the traction limit, v^2 / (2 a), a = 0.4 g (traction_coeff), plus one physics step
    t1 = stamps[8]
    expected = arc(START["initial_base_pose"], u, t1 * 1e-9)
    p = truth[t1].pose.position
    v = float(np.hypot(*u[:2]))
    tol_m = v ** 2 / (2 * 0.4 * 9.81) + v / 240
    assert np.hypot(p.x - expected[0], p.y - expected[1]) < tol_m
    assert abs(yaw_of(truth[t1]) - expected[2]) < 1e-3
    # wheels at H u (eq. 2) and the joints at the commanded speed, from the measurements
    np.testing.assert_allclose(states[8].msg.velocity[7:], robot.H @ u, atol=1e-5)
    q_rate = (states[8].msg.position[:7] - states[1].msg.position[:7]) / ((stamps[8] - stamps[1]) * 1e-9)
    np.testing.assert_allclose(q_rate, qdot, atol=1e-3)

    # beyond the limits: twist scaled to omega_max as a whole, joint speeds clipped to qdot_max
    u_lim = scale_to_wheel_limit(robot.H, u_big, robot.omega_max_rad_s)
    np.testing.assert_allclose(states[11].msg.velocity[7:], robot.H @ u_lim, atol=1e-5)
    assert np.max(np.abs(states[11].msg.velocity[7:])) == pytest.approx(robot.omega_max_rad_s, abs=1e-5)
    np.testing.assert_allclose(states[11].msg.velocity[:2], [0.5, -0.5], atol=1e-3)

    # silence: the last command answered instant 12; the plant holds it until 12 tau + watchdog,
    # then stops every motor: by one control period later everything is at rest
    zero_at = 12 + round(WATCHDOG_S / TAU_S) + 1
    assert np.linalg.norm(states[zero_at - 2].msg.velocity) > 0.1   # still holding
    np.testing.assert_allclose(states[zero_at].msg.velocity, 0.0, atol=1e-4)
    test_session.wait_for_event("watchdog", timeout=10.0)
    st = test_session.wait_for_diagnostics(lambda s: s.name.endswith(": drives") and "watchdog" in s.message, 10.0)
    values = diagnostics_values(st)
    assert values["watchdog.trips"] == "1"
    assert int(values["limits.twist_scaled"]) >= 1 and int(values["limits.joint_speed_clipped"]) >= 1
    token.undeclare()


def _seeded_run(start_node, test_session, seed: int):
    node, token = start_lockstep(start_node, test_session, seed=seed, stop_after_s=8 * TAU_S)
    states = []
    for k in range(9):
        js = test_session.wait_for("joint_states", timeout=20.0)
        states.append(js)
        qdot = tuple(0.3 * np.sin(js.msg.position[:7] + k))  # a controller of the measured state
        test_session.publish("cmd", command(js.stamp_ns, (0.02, 0.01, 0.04), qdot))
    test_session.wait_for_event("finished", timeout=20.0)
    assert node.popen.wait(20.0) == 0
    token.undeclare()
    return [(js.stamp_ns, js.msg.position.tobytes(), js.msg.velocity.tobytes(), js.msg.effort.tobytes())
            for js in states]


def test_lockstep_same_seed_same_joint_state_stream(start_node, test_session):
    a = _seeded_run(start_node, test_session, seed=11)
    b = _seeded_run(start_node, test_session, seed=11)
    assert a == b
    assert len({s[1] for s in a}) == len(a)  # it moved


def test_realtime_commands_watchdog_nan_and_description(start_node, test_session):
    for t in ("joint_states", "diagnostics", "events", "clock", "base_pose_fix"):
        test_session.subscribe(t)
    node = start_node("plant", params={**START})
    inbox = test_session.subscribe("joint_states")
    js = first = test_session.wait_for("joint_states", timeout=10.0)
    # stamps are wall-anchored simulation time
    assert abs(js.stamp_ns - time.time_ns()) < 2e9

    # robot_description: latched, the URDF of the robot model
    desc = test_session.wait_for("robot_description", timeout=10.0)
    assert desc.msg.data == cached_robot("paper").urdf_text

    # a joint-speed command, re-sent each 0.1 s (< watchdog), moves the joint at that speed
    for _ in range(10):
        js = inbox.latest() or js
        test_session.publish("cmd", command(js.stamp_ns, qdot=(0.2, 0, 0, 0, 0, 0, 0), stamp_ns=time.time_ns()))
        time.sleep(0.1)
    js = inbox.latest() or test_session.wait_for("joint_states")
    assert js.msg.velocity[0] == pytest.approx(0.2, abs=1e-3)
    # the loop's latency figure: each command answered the newest joint state here, so its age
    # on arrival is positive and well under a second (a unit slip would show as 1000x)
    st = test_session.wait_for_diagnostics(
        lambda s: s.name.endswith(": drives") and "state_to_command_arrival_us_p50" in diagnostics_values(s), 5.0)
    assert st is not None
    assert 0 < float(diagnostics_values(st)["state_to_command_arrival_us_p50"]) < 1e6

    # a NaN command is dropped and reported; the plant keeps running and keeps the held command
    test_session.publish("cmd", command(js.stamp_ns, qdot=(float("nan"),) + (0.0,) * 6, stamp_ns=time.time_ns()))
    st = test_session.wait_for_diagnostics(
        lambda s: s.name.endswith(": inputs") and diagnostics_values(s).get("cmd/non_finite") == "1", 5.0)
    assert st is not None
    # a stale one (answering an older state) is rejected by the plant's gate
    test_session.publish("cmd", command(first.stamp_ns, qdot=(0.4,) + (0.0,) * 6, stamp_ns=time.time_ns()))
    test_session.wait_for_diagnostics(
        lambda s: s.name.endswith(": drives") and diagnostics_values(s).get("commands.rejected.stale") == "1", 5.0)

    # one more valid command (the watchdog may have fired during the waits above), then
    # silence: every speed is zero in the joint states stamped after the watchdog + one period
    # (0.5 s margin for the last command's way to the plant; stamps are wall-anchored)
    for _ in range(20):  # answering the newest joint state (one that aged on a loaded machine is refused)
        inbox.drain()
        js = test_session.wait_for("joint_states", timeout=5.0)
        test_session.publish("cmd", command(js.stamp_ns, qdot=(0.2, 0, 0, 0, 0, 0, 0), stamp_ns=time.time_ns()))
        try:
            test_session.wait_for_diagnostics(lambda s: s.name.endswith(": drives") and "watchdog" not in s.message,
                                              0.5)
            break
        except TimeoutError:
            continue
    else:
        pytest.fail("no command accepted to re-arm the watchdog")
    test_session.subscribe("diagnostics").drain()
    t_last_ns = time.time_ns()
    time.sleep(WATCHDOG_S + TAU_S + 0.5 + 0.3)
    later = [rx for rx in inbox.drain() if rx.stamp_ns > t_last_ns + (WATCHDOG_S + TAU_S + 0.5) * 1e9]
    assert later
    for rx in later:
        np.testing.assert_allclose(rx.msg.velocity, 0.0, atol=1e-4)
    test_session.wait_for_event("watchdog", timeout=5.0)
    # ... and its WARN went out with the physics step at which it fired, not at the next status
    # refresh (0.2 s) or diagnostics slot: stamps are the plant's clock, which moves with its
    # samples (every 1/joint_state_rate_hz), so the status is at most one sample period after the trip
    warned = test_session.wait_for("diagnostics", 5.0, lambda rx: any(
        st.name.endswith(": drives") and "watchdog" in st.message for st in rx.msg.status))
    drives = next(st for st in warned.msg.status if st.name.endswith(": drives"))
    trip_ns = round(float(diagnostics_values(drives)["watchdog.last_trip_s"]) * 1e9)
    assert -1e9 / JOINT_STATE_RATE_HZ - 1e6 <= warned.stamp_ns - trip_ns <= 1e9 / 240 + 1e6, warned.stamp_ns - trip_ns
    # the clock and the fixes keep flowing
    assert test_session.subscribe("clock").latest().stamp_ns > t_last_ns
    fix = test_session.wait_for("base_pose_fix", timeout=5.0)
    assert abs(fix.msg.pose.pose.position.x - START["initial_base_pose"][0]) < 0.1
    assert fix.msg.pose.covariance[0] == pytest.approx(0.01 ** 2)
    assert node.stop(signal.SIGINT) == 0


def test_starts_from_the_scenario_configuration(start_node, test_session):
    test_session.subscribe("ground_truth/ee_pose")
    test_session.subscribe("joint_states")
    init = InitialState.from_scenario(3)
    # the launch file's resolved scenario (as `mmpc launch` passes it) wins over the params' id
    start_node("plant", params={"scenario": 1},
               scenario={"id": 3, "initial_base_pose": [init.x_m, init.y_m, init.yaw_rad], "initial_q": list(init.q_rad)})
    js = test_session.wait_for("joint_states", timeout=10.0)
    np.testing.assert_allclose(js.msg.position[:7], init.q_rad, atol=1e-6)
    np.testing.assert_allclose(js.msg.velocity, 0.0, atol=1e-3)
    ee = test_session.wait_for("ground_truth/ee_pose", timeout=10.0).msg.pose.position
    from mmpc.model.scenarios import load_scenarios
    np.testing.assert_allclose([ee.x, ee.y, ee.z], load_scenarios()[3].p_init, atol=1e-3)


def test_gui_flag_sets_the_gui_parameter():
    out = subprocess.run([sys.executable, "-m", "mmpc.plant.node", "--gui", "--print-params"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "gui: true" in out.stdout
