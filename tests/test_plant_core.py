"""Unit tests of the plant's physics core (PyBullet DIRECT, no zenoh).

Known facts the core must reproduce: the exact arc of a constant body twist, the wheel map
of eq. (2), the URDF's limits, pinocchio's forward kinematics and gravity torques (an
independent implementation), and bit-identical streams for one seed.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from mmpc.model.mecanum import scale_to_wheel_limit
from mmpc.model.pose import rot_from_quat
from mmpc.model.robot import cached_robot
from mmpc.plant.command import Command
from mmpc.plant.core import InitialState, PlantSim
from mmpc.plant.params import PlantParams

Q_BENT = (0.0, 0.5, 0.0, 1.0, 0.0, 0.5, 0.0)
START = InitialState(1.0, 2.0, 0.3, Q_BENT)


@pytest.fixture(scope="module")
def robot():
    return cached_robot("paper")


def make(robot, start=START, **params) -> PlantSim:
    return PlantSim(PlantParams(**params), start, model=robot)


def cmd(sim: PlantSim, u=(0.0, 0.0, 0.0), qdot=(0.0,) * 7, **kw) -> Command:
    """A command answering the current state, sent now."""
    t = sim.t_ns
    return Command(kw.pop("stamp_ns", t), kw.pop("state_stamp_ns", t), tuple(u), tuple(qdot), **kw)


def run(sim: PlantSim, seconds: float) -> list:
    return [sim.step() for _ in range(round(seconds / sim.dt_s))]


def arc(pose0, u, t_s):
    """Exact pose after t_s of a constant body twist u from pose0 (x, y, yaw): eq. (1) integrated."""
    x, y, yaw = pose0
    u1, u2, w = u
    if abs(w) < 1e-12:
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([x + (c * u1 - s * u2) * t_s, y + (s * u1 + c * u2) * t_s, yaw])
    y1 = yaw + w * t_s
    dx = (u1 * (math.sin(y1) - math.sin(yaw)) + u2 * (math.cos(y1) - math.cos(yaw))) / w
    dy = (-u1 * (math.cos(y1) - math.cos(yaw)) + u2 * (math.sin(y1) - math.sin(yaw))) / w
    return np.array([x + dx, y + dy, y1])


def test_constant_twist_follows_the_exact_arc(robot):
    with make(robot, watchdog_s=10.0) as sim:
        u = np.array([0.03, -0.01, 0.05])
        assert np.max(np.abs(robot.H @ u)) <= robot.omega_max_rad_s  # within limits: no scaling
        assert sim.submit(cmd(sim, u)) is None
        run(sim, 2.0)
        expected = arc((START.x_m, START.y_m, START.yaw_rad), u, 2.0)
        # Tolerance: the base starts from rest under the traction force limit, so it lags by
        # the distance lost while accelerating, v^2 / (2 a) with a = F_max / m, plus one step.
        a = sim._force_limits[0] / sim.total_mass_kg
        v = float(np.linalg.norm(u[:2]))
        tol_m = v ** 2 / (2 * a) + v * sim.dt_s
        assert np.linalg.norm(sim.base_pose[:2] - expected[:2]) < tol_m
        assert abs(sim.base_pose[2] - expected[2]) < 1e-3
        # wheels turn at omega = H u (eq. 2), and the twist the wheels imply is the commanded one
        np.testing.assert_allclose(sim.wheel_omega, robot.H @ u, atol=1e-6)
        # ground truth topic agrees with the joint coordinates
        out = sim.measure()
        np.testing.assert_allclose(out.base_truth.p_world_m[:2], sim.base_pose[:2], atol=1e-9)
        yaw_truth = math.atan2(*rot_from_quat(out.base_truth.quat_xyzw)[[1, 0], 0])
        assert abs(yaw_truth - sim.base_pose[2]) < 1e-6


def test_base_is_limited_by_traction(robot):
    with make(robot, watchdog_s=10.0) as sim:
        sim.submit(cmd(sim, (0.07, 0.0, 0.0)))
        sim.step()
        # from rest, one step cannot reach 0.07 m/s: the velocity gained is at most F dt / m
        dv_max = sim._force_limits[0] * sim.dt_s / sim.total_mass_kg
        assert dv_max < 0.07
        assert np.linalg.norm(sim.base_velocity[:2]) <= dv_max * (1 + 1e-4)  # mass: the dummy links'
        assert sim.status()["base.force_saturated_steps"] == 1


def test_joint_speed_command_moves_the_joint_at_that_speed(robot):
    with make(robot, watchdog_s=10.0) as sim:
        qdot = np.array([0.2, 0.0, -0.3, 0.1, 0.0, 0.0, 0.4])
        sim.submit(cmd(sim, qdot=qdot))
        run(sim, 1.0)
        # 1e-3 rad/s (0.2 % of qdot_max): the residual of PyBullet's iterative solver on the
        # coupled arm (the 5 N m wrist joints feel the others' motion)
        np.testing.assert_allclose(sim.arm_qdot, qdot, atol=1e-3)
        # reached within the first step (torque suffices): lag at most one step's motion + residual
        np.testing.assert_allclose(sim.arm_q - np.array(Q_BENT), qdot * 1.0,
                                   atol=np.max(np.abs(qdot)) * sim.dt_s + 1e-3)


def test_speeds_beyond_the_limits_are_clipped_and_scaled(robot):
    with make(robot, watchdog_s=10.0) as sim:
        u = np.array([0.5, 0.3, 0.0])  # wheels would turn at up to 6 rad/s
        qdot = np.array([2.0, -2.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        sim.submit(cmd(sim, u, qdot))
        run(sim, 0.5)
        u_lim = scale_to_wheel_limit(robot.H, u, robot.omega_max_rad_s)
        assert np.max(np.abs(robot.H @ u_lim)) == pytest.approx(robot.omega_max_rad_s)
        np.testing.assert_allclose(sim.wheel_omega, robot.H @ u_lim, atol=1e-6)
        assert np.max(np.abs(sim.wheel_omega)) <= robot.omega_max_rad_s + 1e-6
        # the twist keeps its direction (scaled as a whole)
        v_body = np.array([[math.cos(-sim.base_pose[2]), -math.sin(-sim.base_pose[2])],
                           [math.sin(-sim.base_pose[2]), math.cos(-sim.base_pose[2])]]) @ sim.base_velocity[:2]
        np.testing.assert_allclose(v_body, u_lim[:2], atol=1e-5)
        np.testing.assert_allclose(sim.arm_qdot[:2], np.sign(qdot[:2]) * robot.qdot_max_rad_s[:2], atol=1e-4)
        st = sim.status()
        assert st["limits.twist_scaled"] == 1 and st["limits.joint_speed_clipped"] == 1
        assert st["violation.wheel_speed.steps"] == 0 and st["violation.joint_speed.steps"] == 0


def test_a_joint_is_not_driven_out_of_its_limits(robot):
    q0 = list(Q_BENT)
    q0[0] = robot.q_upper[0] - 0.05
    with make(robot, start=InitialState(0.0, 0.0, 0.0, tuple(q0)), watchdog_s=10.0) as sim:
        sim.submit(cmd(sim, qdot=(0.5, 0, 0, 0, 0, 0, 0)))
        run(sim, 0.5)  # 0.25 rad of travel commanded, 0.05 rad available
        assert sim.arm_q[0] == pytest.approx(robot.q_upper[0], abs=robot.qdot_max_rad_s[0] * sim.dt_s)
        assert sim.arm_q[0] <= robot.q_upper[0] + 1e-6
        assert abs(sim.arm_qdot[0]) < 1e-3
        st = sim.status()
        assert st["limits.position_guard_steps"] > 0
        assert st["violation.joint_position.steps"] == 0
        # moving back inside is allowed
        sim.submit(cmd(sim, qdot=(-0.5, 0, 0, 0, 0, 0, 0)))
        run(sim, 0.2)
        assert sim.arm_qdot[0] == pytest.approx(-0.5, abs=1e-4)


def test_watchdog_stops_every_motor_and_resumes(robot):
    with make(robot) as sim:  # default watchdog: 2 tau
        p = sim.params
        assert p.watchdog_ns == 2 * p.tau_ns
        sim.submit(cmd(sim, (0.03, -0.01, 0.05), (0.3, -0.3, 0.3, 0.3, 0.3, 0.3, 0.3)))
        run(sim, 2 * p.tau_s)  # still inside the watchdog window: moving
        assert np.linalg.norm(sim.base_velocity) > 0.02 and sim.status()["watchdog.active"] is False
        run(sim, p.tau_s)     # silence > watchdog, then one control period
        assert sim.status()["watchdog.active"] is True
        assert sim.status()["watchdog.trips"] == 1
        assert [kind for kind, _ in sim.gate.take_events()] == ["watchdog"] and sim.gate.take_events() == []
        np.testing.assert_allclose(sim.base_velocity, 0.0, atol=1e-6)
        np.testing.assert_allclose(sim.wheel_omega, 0.0, atol=1e-6)
        np.testing.assert_allclose(sim.arm_qdot, 0.0, atol=1e-4)
        sim.submit(cmd(sim, qdot=(0.2, 0, 0, 0, 0, 0, 0)))
        run(sim, p.tau_s)
        assert sim.status()["watchdog.active"] is False
        assert sim.arm_qdot[0] == pytest.approx(0.2, abs=1e-4)


@pytest.mark.parametrize("bad, reason", [
    (dict(u=(float("nan"), 0.0, 0.0)), "not_finite"),
    (dict(qdot=(0.1,) * 6 + (float("inf"),)), "not_finite"),
    (dict(qdot=(0.1,) * 6), "length"),
    (dict(u=(0.1, 0.0)), "length"),
])
def test_malformed_commands_are_rejected_and_the_plant_keeps_running(robot, bad, reason):
    with make(robot, watchdog_s=10.0) as sim:
        sim.submit(cmd(sim, qdot=(0.1, 0, 0, 0, 0, 0, 0)))
        run(sim, 0.1)
        assert sim.submit(cmd(sim, **bad)) == reason
        run(sim, 0.1)
        assert sim.arm_qdot[0] == pytest.approx(0.1, abs=1e-4)  # the last valid command still holds
        st = sim.status()
        assert st["commands.rejected"] == 1 and st[f"commands.rejected.{reason}"] == 1
        assert sim.gate.take_rejections() == {reason: 1} and sim.gate.take_rejections() == {}  # reported once


def test_stale_future_and_old_commands_are_rejected(robot):
    with make(robot) as sim:
        run(sim, 0.5)
        t = sim.t_ns
        assert sim.submit(cmd(sim, state_stamp_ns=t - 10_000_000)) is None
        assert sim.submit(cmd(sim, state_stamp_ns=t - 20_000_000)) == "stale"   # older than the last applied
        assert sim.submit(cmd(sim, state_stamp_ns=t - 10_000_000)) == "stale"   # a duplicate
        assert sim.submit(cmd(sim, state_stamp_ns=t + 1)) == "future"
        old = t - sim.params.max_command_age_ns - 1
        assert sim.submit(cmd(sim, stamp_ns=old, state_stamp_ns=t)) == "too_old"
        assert sim.submit(cmd(sim, state_stamp_ns=t), awaited_state_ns=t - 1) == "not_awaited"
        assert sim.status()["commands.accepted"] == 1
        assert sim.gate.take_rejections() == {"stale": 2, "future": 1, "too_old": 1, "not_awaited": 1}
        assert sim.submit(cmd(sim, state_stamp_ns=t + 1)) == "future"
        assert sim.gate.take_rejections() == {"future": 1} and sim.gate.rejected["future"] == 2


def test_a_command_answering_an_old_state_is_stale_however_fresh_its_header(robot):
    """A planner frozen mid-solve wakes and sends its answer with a fresh header stamp: the age
    of the state it answers (limit max_command_age_s, default 2 tau) is what refuses it."""
    with make(robot) as sim:
        limit = sim.params.max_command_age_ns
        assert limit == round(2 * sim.params.tau_s * 1e9) == sim.params.watchdog_ns
        run(sim, 1.0)
        t = sim.t_ns
        assert sim.submit(cmd(sim, stamp_ns=t, state_stamp_ns=t - limit - 1)) == "stale"
        assert sim.submit(cmd(sim, stamp_ns=t, state_stamp_ns=t - limit)) is None  # at the limit: still valid
        assert sim.status()["commands.rejected.stale"] == 1 and sim.status()["commands.accepted"] == 1
    with make(robot, max_command_age_s=0.05) as sim:
        run(sim, 1.0)
        t = sim.t_ns
        assert sim.submit(cmd(sim, stamp_ns=t, state_stamp_ns=t - 60_000_000)) == "stale"
        assert sim.submit(cmd(sim, stamp_ns=t, state_stamp_ns=t - 40_000_000)) is None


def test_lockstep_answer_is_never_stale_by_age_however_long_the_solve(robot):
    """Lockstep: the plant's time stands still while it awaits, so the answer to the awaited
    instant is 0 s old on arrival (a wall-clock wait of any length does not age it)."""
    with make(robot, mode="lockstep") as sim:
        for _ in range(4):
            sim.step_period()
        awaited = sim.t_ns
        # the planner's header stamp is its clock topic's time: the same instant
        assert sim.submit(cmd(sim, stamp_ns=awaited, state_stamp_ns=awaited), awaited_state_ns=awaited) is None
        sim.step_period()
        # an answer to the previous instant arriving late is refused (not awaited, not newer)
        assert sim.submit(cmd(sim, state_stamp_ns=awaited), awaited_state_ns=sim.t_ns) == "stale"


def test_ground_truth_matches_pinocchio_forward_kinematics(robot):
    with make(robot, watchdog_s=10.0) as sim:
        sim.submit(cmd(sim, (0.03, 0.01, -0.05), (0.2, -0.1, 0.3, 0.2, -0.4, 0.3, 0.5)))
        run(sim, 0.5)
        out = sim.measure()
        p, R = robot.fk_world_ee(sim.base_pose, sim.arm_q)
        np.testing.assert_allclose(out.ee_truth.p_world_m, p, atol=1e-6)
        np.testing.assert_allclose(rot_from_quat(out.ee_truth.quat_xyzw), R, atol=1e-6)


def test_holding_efforts_are_the_gravity_torques(robot):
    """At rest the arm's motors carry gravity: effort = g(q) from pinocchio's RNEA."""
    with make(robot) as sim:
        run(sim, 0.1)
        js = sim.measure().joint_state
        g = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), sim.arm_q)
        np.testing.assert_allclose(js.effort[:7], g, atol=1e-3 * np.max(np.abs(g)))
        assert np.max(np.abs(g)) > 1.0  # a posture where gravity matters


def test_sample_rates_and_stamps(robot):
    with make(robot, fix_latency_s=0.05) as sim:
        outs = [sim.measure()] + run(sim, 1.0)
        js = [o.joint_state.stamp_ns for o in outs if o.joint_state is not None]
        fixes = [(o.t_ns, f.stamp_ns) for o in outs for f in o.base_fixes]
        instants = [o.t_ns for o in outs if o.control_instant]
        # the 80 Hz grid over [0, 1] s (81 samples, every 3 physics steps), evenly spaced, and the
        # control instants on it (tau = 0.15 s = 12 samples)
        assert PlantParams().joint_state_rate_hz == 80.0
        assert len(js) == 81 and js == sorted(set(js))
        assert set(np.diff(js)) == {12_500_000}
        assert set(instants) <= set(js)
        assert instants == [round(k * 0.15e9) for k in range(7)]
        # 10 Hz fixes stamped at sampling, published 50 ms later; the last 50 ms still in the pipe
        assert [s for _, s in fixes] == [round(k * 0.1e9) for k in range(10)]
        assert all(pub - s == pytest.approx(0.05e9, abs=sim.dt_s * 1e9) for pub, s in fixes)


def test_lockstep_joint_states_only_at_control_instants(robot):
    with make(robot, mode="lockstep") as sim:
        outs = [sim.measure()] + [o for _ in range(3) for o in sim.step_period()]
        js = [o.joint_state.stamp_ns for o in outs if o.joint_state is not None]
        assert js == [round(k * 0.15e9) for k in range(4)]
        assert sum(o.ee_truth is not None for o in outs) == 3 * 12 + 1  # ground truth keeps its 80 Hz


def test_fix_noise_has_the_shared_standard_deviations(robot):
    with make(robot, seed=3) as sim:
        fixes = [sim._fix_sample(0) for _ in range(4000)]
        err = np.array([[f.x_m - START.x_m, f.y_m - START.y_m, f.yaw_rad - START.yaw_rad] for f in fixes])
        nz = sim.params.noise
        # std of 4000 normal samples: relative standard error 1/sqrt(2*4000) = 1.1 %; 5 % is > 4 sigma
        np.testing.assert_allclose(err.std(axis=0), [nz.fix_position_std_m] * 2 + [nz.fix_yaw_std_rad], rtol=0.05)
        for mean, std in zip(err.mean(axis=0), [nz.fix_position_std_m] * 2 + [nz.fix_yaw_std_rad]):
            assert abs(mean) < 4 * std / math.sqrt(len(fixes))
        assert fixes[0].covariance[0, 0] == pytest.approx(nz.fix_position_std_m ** 2)


def _stream(robot, seed: int) -> list[tuple]:
    with make(robot, seed=seed, mode="lockstep") as sim:
        out = [sim.measure()]
        for k in range(4):
            js = out[-1].joint_state
            # a deterministic "controller" of the measured state
            sim.submit(Command(js.stamp_ns, js.stamp_ns, (0.02, 0.01, 0.05),
                               tuple(0.3 * np.sin(js.position[:7] + k))))
            out = sim.step_period()
        return [(o.joint_state.stamp_ns, o.joint_state.position.tobytes(), o.joint_state.velocity.tobytes(),
                 o.joint_state.effort.tobytes()) for o in out if o.joint_state is not None]


def test_same_seed_same_stream_other_seed_other_noise(robot):
    a, b, c = _stream(robot, 7), _stream(robot, 7), _stream(robot, 8)
    assert a == b
    assert [s[0] for s in a] == [s[0] for s in c] and a != c


def test_ee_box_violations_are_counted(robot):
    with make(robot, ee_box_lower_m=(-3.0, -3.0, 0.4), ee_box_upper_m=(3.0, 3.0, 0.9)) as sim:
        p, _ = sim.ee_pose()
        assert p[2] > 0.9
        run(sim, 0.1)
        st = sim.status()
        assert st["violation.ee_box.steps"] == round(0.1 / sim.dt_s)
        assert st["violation.ee_box.episodes"] == 1
        assert st["violation.ee_box.worst_m"] == pytest.approx(p[2] - 0.9, abs=1e-4)


def test_params_are_checked():
    from mmpc.errors import ConfigError
    with pytest.raises(ConfigError, match="whole number"):
        PlantParams(tau_s=0.15, physics_dt_s=0.007)
    with pytest.raises(ConfigError, match="mode"):
        PlantParams(mode="fast")


def test_monitor_counts_each_kind_of_violation():
    from mmpc.plant.monitor import ConstraintMonitor

    m = ConstraintMonitor(q_lower_rad=np.full(7, -1.0), q_upper_rad=np.full(7, 1.0), qdot_max_rad_s=np.full(7, 0.5),
                          omega_max_rad_s=0.6, ee_lower_m=np.array([-3.0, -3.0, 0.4]),
                          ee_upper_m=np.array([3.0, 3.0, 1.43]), joint_limit_tol_rad=1e-3, speed_limit_tol=0.02)
    ok = dict(q_rad=np.zeros(7), qdot_rad_s=np.full(7, 0.5), omega_rad_s=np.full(4, -0.6),
              p_world_ee_m=np.array([0.0, 0.0, 1.0]))
    m.update(**ok)  # at the limits exactly: nothing counted
    m.update(**{**ok, "q_rad": np.r_[1.0005, np.zeros(6)]})  # inside the tolerance
    m.update(**{**ok, "q_rad": np.r_[np.zeros(6), -1.01]})
    m.update(**{**ok, "qdot_rad_s": np.r_[0.52, np.zeros(6)]})  # 4 % over
    m.update(**{**ok, "omega_rad_s": np.r_[0.0, 0.0, 0.0, -0.7]})
    m.update(**{**ok, "p_world_ee_m": np.array([0.0, 0.0, 0.35])})
    m.update(**{**ok, "p_world_ee_m": np.array([0.0, 0.0, 0.30])})
    s = m.summary(dt_s=0.01)
    assert s["violation.joint_position.steps"] == 1 and s["violation.joint_position.worst_rad"] == pytest.approx(0.01)
    assert s["violation.joint_speed.steps"] == 1 and s["violation.joint_speed.worst_rad_per_s"] == pytest.approx(0.02)
    assert s["violation.wheel_speed.steps"] == 1 and s["violation.wheel_speed.worst_rad_per_s"] == pytest.approx(0.1)
    assert s["violation.ee_box.steps"] == 2 and s["violation.ee_box.episodes"] == 1
    assert s["violation.ee_box.worst_m"] == pytest.approx(0.1) and s["violation.ee_box.time_s"] == pytest.approx(0.02)


def test_monitor_tells_a_saturated_drive_from_a_violation_of_U():
    from mmpc.plant.monitor import ConstraintMonitor

    m = ConstraintMonitor(q_lower_rad=np.full(7, -1.0), q_upper_rad=np.full(7, 1.0), qdot_max_rad_s=np.full(7, 0.5),
                          omega_max_rad_s=0.6, ee_lower_m=None, ee_upper_m=None, joint_limit_tol_rad=1e-3,
                          speed_limit_tol=0.02)
    fast = dict(q_rad=np.zeros(7), qdot_rad_s=np.r_[0.0, 0.6, np.zeros(5)], omega_rad_s=np.zeros(4), p_world_ee_m=None)
    m.update(**fast, arm_saturated=np.r_[False, True, np.zeros(5, bool)])   # back-driven at full torque
    m.update(**fast, arm_saturated=np.r_[True, False, np.zeros(5, bool)])   # another joint saturated: no excuse
    m.update_motor_targets(np.full(7, 0.5), np.full(4, 0.6))                 # on the limits: inside U
    m.update_motor_targets(np.r_[0.5 + 1e-6, np.zeros(6)], np.zeros(4))    # a target outside U
    s, t = m.summary(dt_s=0.01), m.tracking_summary(dt_s=0.01)
    assert t["tracking.joint_speed.steps"] == 1 and t["tracking.joint_speed.worst_rad_per_s"] == pytest.approx(0.1)
    assert s["violation.joint_speed.steps"] == 1 and s["violation.joint_speed.worst_rad_per_s"] == pytest.approx(0.1)
    assert s["violation.motor_command.steps"] == 1 and s["violation.motor_command.worst_rad_per_s"] == pytest.approx(1e-6)


def test_a_speed_overshoot_is_a_saturated_drive_and_rigid_body_dynamics(robot):
    """Full-speed reversal of every joint: wam_j2 is back-driven past 0.5 rad/s; the plant counts it
    as tracking (its torque at the URDF effort), and pinocchio's ABA with the torques PyBullet
    applied gives the same speeds (an independent implementation of the dynamics)."""
    import pinocchio as pin
    from mmpc.model.variants import urdf_path

    m = pin.buildModelFromUrdf(str(urdf_path(robot.variant, planar=True)))
    d = m.createData()
    with make(robot, watchdog_s=10.0) as sim:
        names = ["base_x_joint", "base_y_joint", "base_yaw_joint", *robot.wheel_joint_names, *robot.arm_joint_names]
        joints = [m.joints[m.getJointId(n)] for n in names]
        qdot = 0.5 * np.array([1, -1, 1, -1, 1, -1, 1.0])
        sim.submit(cmd(sim, qdot=qdot))
        run(sim, 0.2)
        sim.submit(cmd(sim, qdot=-qdot))
        worst, max_err = 0.0, 0.0
        for _ in range(12):
            st0 = sim._bc.getJointStates(sim.body, sim._all_idx)
            sim.step()
            st1 = sim._bc.getJointStates(sim.body, sim._all_idx)
            q, v, tau = pin.neutral(m), np.zeros(m.nv), np.zeros(m.nv)
            for jm, s0, s1 in zip(joints, st0, st1):
                q[jm.idx_q:jm.idx_q + jm.nq] = [math.cos(s0[0]), math.sin(s0[0])] if jm.nq == 2 else [s0[0]]
                v[jm.idx_v], tau[jm.idx_v] = s0[1], s1[3]
            v1 = v + sim.dt_s * pin.aba(m, d, q, v, tau)
            v1_arm = np.array([v1[jm.idx_v] for jm in joints[-7:]])
            ratio = float(np.max(np.abs(sim.arm_qdot) / robot.qdot_max_rad_s))
            if ratio > worst:  # the step of the largest overshoot
                worst, max_err = ratio, float(np.max(np.abs(v1_arm - sim.arm_qdot)))
        st = sim.status()
    assert worst > 1.05  # the overshoot is real ...
    assert st["tracking.joint_speed.steps"] > 0 and st["violation.joint_speed.steps"] == 0  # ... and saturated
    assert st["violation.motor_command.steps"] == 0
    # rigid-body dynamics under the applied torques, at the step of the largest overshoot (the
    # later braking steps agree to ~0.03 rad/s only: PyBullet's reported torque is not the
    # whole impulse there; not investigated further)
    assert max_err < 1e-3, max_err


@pytest.mark.parametrize("rate_hz", [100.0, 90.0, 500.0])
def test_a_sample_rate_that_is_not_a_whole_number_of_physics_steps_is_refused(rate_hz):
    from mmpc.errors import ConfigError

    with pytest.raises(ConfigError, match="joint_state_rate_hz.*whole number of physics steps"):
        PlantParams(joint_state_rate_hz=rate_hz)
    assert PlantParams(joint_state_rate_hz=120.0).joint_state_rate_hz == 120.0  # 2 steps


def test_manipulability_is_checked_at_the_joint_state_rate(robot):
    q_up = (0.0,) * 7  # straight up: singular, det(J J^T) = 0
    with make(robot, start=InitialState(0.0, 0.0, 0.0, q_up), manipulability_min=1e-6) as sim:
        assert robot.manipulability(q_up) < 1e-12
        run(sim, 0.1)
        st = sim.status()
        assert st["violation.manipulability.steps"] == 9  # the 80 Hz grid 0, 12.5, ..., 100 ms
        assert st["violation.manipulability.episodes"] == 1
        assert st["violation.manipulability.time_s"] == pytest.approx(9 / 80)
    with make(robot, manipulability_min=1e-6) as sim:  # the bent posture is regular
        run(sim, 0.1)
        assert sim.status()["violation.manipulability.steps"] == 0


def test_gui_without_a_display_is_a_config_error(robot, monkeypatch):
    from mmpc.errors import ConfigError
    monkeypatch.delenv("DISPLAY", raising=False)
    with pytest.raises(ConfigError, match="display"):
        make(robot, gui=True)
