"""mmpc.model.metrics: the paper's thresholds, errors, settling and U, and the exact base integration."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mmpc.model import frames, metrics
from mmpc.model.pose import rot_z


def test_thresholds_are_strict_and_nan_is_outside():
    assert metrics.within_thresholds(0.999e-3, 0.99e-5)
    assert not metrics.within_thresholds(1e-3, 0.0)        # "below 1 mm": 1 mm itself is out
    assert not metrics.within_thresholds(0.0, 1e-5)
    assert not metrics.within_thresholds(math.nan, 0.0)
    inside = metrics.within_thresholds(np.array([0.0, 2e-3, 0.0]), np.array([0.0, 0.0, 1.0]))
    assert inside.tolist() == [True, False, False]


def test_settling_is_the_start_of_the_final_run_inside():
    t = np.arange(6) * 0.5
    assert metrics.settling_index([True, False, True, True, False, True]) == 5
    assert metrics.settling_time_s(t, [False, True, False, True, True, True]) == 1.5
    assert metrics.settling_time_s(t, [True] * 6) == 0.0
    assert metrics.settling_index([True, True, False]) is None
    assert metrics.settling_index([]) is None


def test_errors_of_eq16():
    assert metrics.position_error_m([1.0, 2.0, 2.0], [0.0, 0.0, 0.0]) == 3.0
    # 3 - tr(R R_r^T) = 2 (1 - cos angle)
    assert metrics.orientation_error(rot_z(0.3), np.eye(3)) == pytest.approx(2.0 * (1.0 - math.cos(0.3)))


def test_u_violation_relative_and_inf_for_nan():
    H = np.eye(4, 3)
    qdot_max = np.full(7, 2.0)
    assert metrics.u_violation(H, 1.0, qdot_max, [0.5, 0.0, 0.0], np.zeros(7)) == pytest.approx(-0.5)
    assert metrics.u_violation(H, 1.0, qdot_max, [0.0, 0.0, 0.0], [3.0] + [0.0] * 6) == pytest.approx(0.5)
    assert metrics.u_violation(H, 1.0, qdot_max, [1.5, 0.0, 0.0], np.zeros(7)) == pytest.approx(0.5)
    assert metrics.u_violation(H, 1.0, qdot_max, [math.nan, 0.0, 0.0], np.zeros(7)) == math.inf


@pytest.mark.parametrize("u", [(0.2, -0.1, 0.0), (0.2, 0.1, 0.7), (0.0, 0.0, -1.2)])
def test_base_integration_is_exact(u):
    pose, tau = np.array([0.3, -0.2, 0.9]), 0.4
    x, y, yaw = pose
    n = 20000
    h = tau / n
    for _ in range(n):  # midpoint rule, fine steps
        c, s = math.cos(yaw + 0.5 * h * u[2]), math.sin(yaw + 0.5 * h * u[2])
        x, y, yaw = x + h * (c * u[0] - s * u[1]), y + h * (s * u[0] + c * u[1]), yaw + h * u[2]
    np.testing.assert_allclose(metrics.integrate_base_pose(pose, u, tau), [x, y, yaw], atol=1e-9)


def test_frames_one_inertial_name_on_the_wire():
    from mmpc.estimator import messages as est
    from mmpc.msgs import obstacles
    from mmpc.plant import wire

    assert frames.ODOM_FRAME == "odom" and frames.WORLD_FRAME == "world"
    assert wire.ODOM_FRAME == est.ODOM_FRAME == obstacles.FRAME == frames.ODOM_FRAME
    assert est.WORLD_FRAME == frames.WORLD_FRAME != frames.ODOM_FRAME
