"""The prediction model f_mm (eq. 11, corrected) against the exact motion of the robot."""
import math

import numpy as np
import pytest

from mmpc.errors import ModelError
from mmpc.model.mecanum import scale_to_wheel_limit
from mmpc.model.pose import so3_distance, vec9
from mmpc.model.prediction import (NU, NX, Control, PredictionState, StateIndex, prediction_model,
                                   state_from_measurement)
from mmpc.model.robot import cached_robot

RNG = np.random.default_rng(5)
TAU_S = 0.15  # the paper's sampling time


def exact_base(base_pose, u, t):
    """Base pose after t seconds of the constant body twist u (eq. 1 integrated exactly)."""
    x, y, yaw = base_pose
    u1, u2, u3 = u
    if abs(u3) < 1e-12:
        dx, dy = t * (math.cos(yaw) * u1 - math.sin(yaw) * u2), t * (math.sin(yaw) * u1 + math.cos(yaw) * u2)
    else:
        yaw_t = yaw + u3 * t
        s, c = math.sin(yaw_t) - math.sin(yaw), math.cos(yaw_t) - math.cos(yaw)
        dx, dy = (s * u1 + c * u2) / u3, (-c * u1 + s * u2) / u3
    return np.array([x + dx, y + dy, yaw + u3 * t])


def exact_state(robot, base_pose, q, w, t):
    """The 20-state of the exactly integrated configuration: base for constant twist, q + t qdot."""
    c = Control.unpack(w)
    return state_from_measurement(exact_base(base_pose, c.u, t), q + t * c.qdot, robot)


def random_case(robot):
    q = RNG.uniform(0.8 * robot.q_lower, 0.8 * robot.q_upper)
    base = RNG.uniform([-2, -2, -math.pi], [2, 2, math.pi])
    u = scale_to_wheel_limit(robot.H, RNG.normal(size=3), robot.omega_max_rad_s)   # at the wheel limit
    qdot = RNG.uniform(-robot.qdot_max_rad_s, robot.qdot_max_rad_s)
    return base, q, Control(u, qdot).pack()


def one_step_errors(model, robot, base, q, w, tau_s):
    """(position error m, orientation error |theta_pred - theta_exact|_inf) of one prediction step."""
    x0 = state_from_measurement(base, q, robot)
    err = model.predict(x0, w, tau_s) - exact_state(robot, base, q, w, tau_s)
    assert np.abs(err[StateIndex.q]).max() < 1e-15 and abs(err[StateIndex.yaw][0]) < 1e-15  # exact parts
    return np.abs(err[StateIndex.p]).max(), np.abs(err[StateIndex.theta]).max()


def report(capsys, message):
    """Print to the terminal even when pytest captures output (the figures belong in the test log)."""
    with capsys.disabled():
        print("\n" + message)


def test_state_and_control_views_round_trip():
    robot = cached_robot("paper")
    x = state_from_measurement((1.0, 2.0, 0.3), np.full(7, 0.1), robot)
    s = PredictionState.unpack(x)
    assert x.shape == (NX,) and np.array_equal(s.pack(), x)
    assert np.allclose(s.R_world_ee, robot.fk_world_ee((1.0, 2.0, 0.3), np.full(7, 0.1))[1])
    assert np.array_equal(s.theta, vec9(s.R_world_ee)) and s.yaw_rad == 0.3
    assert np.array_equal(x[StateIndex.q], s.q)
    w = Control(np.arange(3.0), np.arange(7.0)).pack()
    assert w.shape == (NU,) and np.array_equal(Control.unpack(w).qdot, np.arange(7.0))
    with pytest.raises(ModelError):
        PredictionState.unpack(np.zeros(19))


@pytest.mark.parametrize("variant", ["paper", "pedestal"])
def test_model_rate_equals_the_exact_rate(variant):
    """J_mm(x) w is d/dt of the exact motion at t = 0 (central differences in t): this checks each
    correction of robot.md (rotated arm Jacobian, Theta from R_E^I, mount-aware psi, carried yaw)."""
    robot, model = cached_robot(variant), prediction_model(variant)
    h = 1e-5
    for _ in range(20):
        base, q, w = random_case(robot)
        x0 = state_from_measurement(base, q, robot)
        rate_exact = (exact_state(robot, base, q, w, h) - exact_state(robot, base, q, w, -h)) / (2 * h)
        rate_model = np.array(model.f_cont_fn(x0, w)).ravel()
        assert np.abs(rate_model - rate_exact).max() < 1e-6


def test_one_step_error_shrinks_as_tau_squared(record_property, capsys):
    robot, model = cached_robot("paper"), prediction_model("paper")
    e_p, e_th, ratios = [], [], []
    for _ in range(20):
        base, q, w = random_case(robot)
        big = one_step_errors(model, robot, base, q, w, TAU_S)
        small = one_step_errors(model, robot, base, q, w, TAU_S / 2)
        e_p.append(big[0])
        e_th.append(big[1])
        ratios += [big[0] / small[0], big[1] / small[1]]
    ratios = np.array(ratios)
    message = (f"one-step prediction error at tau = {TAU_S} s (20 random states, controls at the speed limits): "
               f"position max {max(e_p):.3e} m (median {np.median(e_p):.3e}), theta max {max(e_th):.3e} "
               f"(median {np.median(e_th):.3e}); ratio err(tau)/err(tau/2) {ratios.min():.2f}..{ratios.max():.2f}"
               " (tau^2: 4)")
    report(capsys, message)
    record_property("one_step_position_error_m_tau_0.15_max", float(max(e_p)))
    record_property("one_step_theta_error_tau_0.15_max", float(max(e_th)))
    assert np.all((ratios > 3.5) & (ratios < 4.5)), message


def test_paper_start_prediction_error(record_property, capsys):
    """The figure for the paper's start (scenario 1, the nearly singular posture), for the record."""
    from mmpc.model.scenarios import load_scenarios

    robot, model = cached_robot("paper"), prediction_model("paper")
    s = load_scenarios()[1]
    u = scale_to_wheel_limit(robot.H, np.array([-1.0, 0.0, 0.5]), robot.omega_max_rad_s)
    w = Control(u, np.full(7, robot.qdot_max_rad_s[0]) * np.array([1, -1, 1, -1, 1, -1, 1])).pack()
    e1 = one_step_errors(model, robot, s.initial_base_pose, s.initial_q, w, TAU_S)
    e2 = one_step_errors(model, robot, s.initial_base_pose, s.initial_q, w, TAU_S / 2)
    message = (f"scenario 1 start, every speed at its limit: one-step error at tau = {TAU_S} s: position "
               f"{e1[0]:.3e} m, theta {e1[1]:.3e}; at tau/2: {e2[0]:.3e} m, {e2[1]:.3e}")
    report(capsys, message)
    record_property("scenario1_one_step_position_error_m_tau_0.15", float(e1[0]))
    assert 3.5 < e1[0] / e2[0] < 4.5 and 3.5 < e1[1] / e2[1] < 4.5, message


def test_euler_step_drift_from_so3(record_property, capsys):
    """robot.md item 6: theta_next = f((I + tau S(omega)) R), whose distance from SO(3) is
    sqrt(2) (sqrt(1 + tau^2 |omega|^2) - 1): measured, and checked against that formula."""
    robot, model = cached_robot("paper"), prediction_model("paper")
    drifts = []
    for _ in range(20):
        base, q, w = random_case(robot)
        c = Control.unpack(w)
        x0 = state_from_measurement(base, q, robot)
        R_next = PredictionState.unpack(model.predict(x0, w, TAU_S)).R_world_ee
        R_b = np.array([[math.cos(base[2]), -math.sin(base[2]), 0], [math.sin(base[2]), math.cos(base[2]), 0],
                        [0, 0, 1]])
        omega = np.array([0, 0, c.u[2]]) + R_b @ robot.jacobian_base(q)[3:] @ c.qdot
        expected = math.sqrt(2) * (math.sqrt(1 + TAU_S ** 2 * omega @ omega) - 1)
        drift = so3_distance(R_next)
        assert abs(drift - expected) < 1e-12
        drifts.append(drift)
    message = (f"SO(3) drift of one Euler step at tau = {TAU_S} s, ||R_pred - proj_SO3(R_pred)||_F: "
               f"max {max(drifts):.3e}, median {np.median(drifts):.3e} (controls at the speed limits)")
    report(capsys, message)
    record_property("so3_drift_tau_0.15_max", float(max(drifts)))
