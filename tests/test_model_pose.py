"""Pose utilities and the mecanum wheel map: known facts, round trips, an independent derivation."""
import math

import numpy as np
import pytest

from mmpc.errors import ModelError
from mmpc.model.mecanum import (WHEEL_ORDER, scale_to_wheel_limit, twist_from_wheels, wheel_map,
                                wheel_positions, wheel_speeds)
from mmpc.model.pose import (is_rotation, mat_from_vec9, orientation_error_metric, project_so3, quat_from_rot,
                             rot_from_quat, rot_x, rot_y, rot_z, rot_zyx, rotation_angle, skew, so3_distance,
                             vec9, zyx_from_rot)

RNG = np.random.default_rng(7)


def random_rotation():
    q = RNG.normal(size=4)
    return rot_from_quat(q)


def test_elementary_rotations_turn_axes_the_right_way():
    assert np.allclose(rot_z(math.pi / 2) @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(rot_x(math.pi / 2) @ [0, 1, 0], [0, 0, 1])
    assert np.allclose(rot_y(math.pi / 2) @ [0, 0, 1], [1, 0, 0])


def test_zyx_is_rz_ry_rx_and_inverts():
    for _ in range(500):
        a, b, c = RNG.uniform(-math.pi, math.pi), RNG.uniform(-1.5, 1.5), RNG.uniform(-math.pi, math.pi)
        R = rot_zyx(a, b, c)
        assert np.allclose(R, rot_z(a) @ rot_y(b) @ rot_x(c), atol=1e-15)
        assert np.allclose(zyx_from_rot(R), [a, b, c], atol=1e-12)


def test_zyx_gimbal_lock_still_reproduces_the_rotation():
    for b in (math.pi / 2, -math.pi / 2):
        R = rot_zyx(0.7, b, -0.2)
        assert np.allclose(rot_zyx(*zyx_from_rot(R)), R, atol=1e-12)


def test_vec9_stacks_columns_eq3():
    R = random_rotation()
    theta = vec9(R)
    assert np.array_equal(theta[0:3], R[:, 0]) and np.array_equal(theta[3:6], R[:, 1])
    assert np.array_equal(theta[6:9], R[:, 2])
    assert np.array_equal(mat_from_vec9(theta), R)
    with pytest.raises(ModelError):
        mat_from_vec9(np.zeros(8))


def test_projection_is_nearest_rotation():
    R = random_rotation()
    M = R + 0.05 * RNG.normal(size=(3, 3))
    P = project_so3(M)
    assert is_rotation(P)
    d = np.linalg.norm(M - P)
    assert abs(so3_distance(M) - d) < 1e-15
    for _ in range(200):  # no random rotation is nearer
        assert np.linalg.norm(M - random_rotation()) >= d - 1e-12
    assert np.allclose(project_so3(R), R, atol=1e-14)
    # a reflection is projected onto a proper rotation
    assert np.linalg.det(project_so3(np.diag([1.0, 1.0, -1.0]))) > 0


def test_orientation_metric_eq17_is_2_1_minus_cos_angle():
    for _ in range(100):
        R, R_ref = random_rotation(), random_rotation()
        angle = rotation_angle(R, R_ref)
        assert abs(orientation_error_metric(R, R_ref) - 2 * (1 - math.cos(angle))) < 1e-12
        e_theta = vec9(np.eye(3)) - vec9(R.T @ R_ref)            # the paper's 9-vector error
        assert abs(orientation_error_metric(R, R_ref) - 0.5 * e_theta @ e_theta) < 1e-12
    assert orientation_error_metric(np.eye(3), np.eye(3)) == 0.0
    assert abs(orientation_error_metric(rot_x(math.pi), np.eye(3)) - 4.0) < 1e-15


def test_quaternion_round_trip_and_ros_order():
    assert np.allclose(quat_from_rot(rot_z(math.pi / 2)), [0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    for _ in range(500):
        R = random_rotation()
        q = quat_from_rot(R)
        assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-15
        assert np.allclose(rot_from_quat(q), R, atol=1e-14)
    for R in (rot_x(math.pi), rot_y(math.pi), rot_z(math.pi)):  # the w = 0 branches
        assert np.allclose(rot_from_quat(quat_from_rot(R)), R, atol=1e-14)
    with pytest.raises(ModelError):
        rot_from_quat([0, 0, 0, 0])


def test_skew_is_the_cross_product():
    v, x = RNG.normal(size=3), RNG.normal(size=3)
    assert np.allclose(skew(v) @ x, np.cross(v, x))


# ---------------------------------------------------------------- mecanum, eq. (2)
R_W, L, W = 0.127, 0.2225, 0.2045


def test_wheel_map_is_eq2():
    H = wheel_map(R_W, L, W)
    k = L + W
    assert np.allclose(H * R_W, [[1, -1, -k], [1, 1, k], [1, -1, k], [1, 1, -k]])
    assert WHEEL_ORDER == ("front_left", "front_right", "rear_right", "rear_left")


def test_wheel_map_matches_mecanum_kinematics_at_the_wheel_positions():
    """Independent derivation: rolling without slip along the wheel, free along the rollers at
    +-45 deg; the X pattern seen from above (front-left and rear-right rollers at -45 deg)."""
    gammas = {"front_left": -math.pi / 4, "front_right": math.pi / 4, "rear_right": -math.pi / 4,
              "rear_left": math.pi / 4}
    H = wheel_map(R_W, L, W)
    for row, (name, (x, y)) in zip(H, wheel_positions(L, W).items()):
        for _ in range(20):
            u = RNG.normal(size=3)
            v_contact = np.array([u[0] - u[2] * y, u[1] + u[2] * x])  # velocity of the wheel centre
            omega = (v_contact[0] + math.tan(gammas[name]) * v_contact[1]) / R_W
            assert abs(row @ u - omega) < 1e-12, name


def test_twist_from_wheels_inverts_and_scaling_keeps_direction():
    H = wheel_map(R_W, L, W)
    u = np.array([0.05, -0.02, 0.1])
    assert np.allclose(twist_from_wheels(H, wheel_speeds(H, u)), u, atol=1e-14)
    big = np.array([1.0, 0.5, 0.3])
    s = scale_to_wheel_limit(H, big, 0.6)
    assert abs(np.max(np.abs(H @ s)) - 0.6) < 1e-12
    assert np.allclose(np.cross(s, big), 0, atol=1e-12) and s @ big > 0
    small = np.array([0.01, 0, 0])
    assert np.array_equal(scale_to_wheel_limit(H, small, 0.6), small)
    # robot.md: one axis caps at 0.6 r, turning only at 0.6 r / (l + w)
    assert abs(scale_to_wheel_limit(H, [1, 0, 0], 0.6)[0] - 0.6 * R_W) < 1e-15
    assert abs(scale_to_wheel_limit(H, [0, 0, 1], 0.6)[2] - 0.6 * R_W / (L + W)) < 1e-15
