"""The Trajectory core: interpolation in position and on SO(3), the preview, loading, the load-time checks,
and the wire form (nav_msgs/Path)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mmpc.errors import ConfigError, MessageError
from mmpc.model.pose import is_rotation, rot_x, rot_z, rot_zyx, rotation_angle
from mmpc.model.robot import cached_robot
from mmpc.model.trajectory import Trajectory, TrajectoryLimits, load_trajectory, slerp, so3_exp, so3_log
from mmpc.msgs import codec
from mmpc.msgs.trajectory import path_msg, trajectory_from_path
from mmpc.paths import LAUNCH_DIR

BOX = (np.array([-3.0, -3.0, 0.4]), np.array([3.0, 3.0, 1.43]))
LIMITS = TrajectoryLimits(max_speed_m_s=0.5, max_angular_speed_rad_s=1.0)


def line(interpolation="linear", R1=None) -> Trajectory:
    return Trajectory([0.0, 10.0], [[0.0, 0.0, 1.0], [1.0, 2.0, 1.0]], [np.eye(3), rot_z(1.0) if R1 is None else R1],
                      interpolation=interpolation)


def circle(n=24, radius=0.3, period_s=20.0, interpolation="cubic", repeat=1) -> Trajectory:
    t = np.linspace(0.0, period_s, n + 1)
    a = 2 * np.pi * t / period_s
    P = np.c_[radius * np.cos(a), radius * np.sin(a), np.full(a.size, 1.0)]
    P[-1] = P[0]
    return Trajectory(t, P, [np.eye(3)] * (n + 1), interpolation=interpolation, repeat=repeat)


def test_so3_log_exp_round_trip_and_slerp_is_the_geodesic():
    rng = np.random.default_rng(3)
    for _ in range(50):
        w = rng.normal(size=3)
        w *= rng.uniform(0.0, math.pi - 1e-3) / np.linalg.norm(w)
        R = so3_exp(w)
        assert is_rotation(R)
        np.testing.assert_allclose(so3_log(R), w, atol=1e-9)
    R0, R1 = rot_zyx(0.3, -0.4, 1.2), rot_zyx(-1.0, 0.5, 0.1)
    total = rotation_angle(R1, R0)
    for s in (0.0, 0.25, 0.5, 1.0):
        Rs = slerp(R0, R1, s)
        assert is_rotation(Rs)
        assert rotation_angle(Rs, R0) == pytest.approx(s * total, abs=1e-7)        # on the geodesic:
        assert rotation_angle(R1, Rs) == pytest.approx((1 - s) * total, abs=1e-7)  # the angles add up
    np.testing.assert_allclose(so3_log(rot_x(math.pi)), [math.pi, 0, 0], atol=1e-6)  # a half turn


def test_linear_interpolation_and_the_ends_are_held():
    tr = line()
    p, R = tr.pose(2.5)
    np.testing.assert_allclose(p, [0.25, 0.5, 1.0], atol=1e-12)
    np.testing.assert_allclose(R, rot_z(0.25), atol=1e-12)
    np.testing.assert_allclose(tr.pose(-1.0)[0], [0, 0, 1])   # before the start: the first pose
    np.testing.assert_allclose(tr.pose(99.0)[1], rot_z(1.0), atol=1e-12)  # after the end: the last


def test_cubic_passes_through_the_waypoints_starts_and_stops_at_rest_and_is_c1():
    tr = Trajectory([0, 4, 10, 12], [[0, 0, 1], [1, 0, 1], [1, 2, 0.8], [0, 2, 0.8]], [np.eye(3)] * 4)
    for t, p in zip(tr.t_s, tr.p_world_ee):
        np.testing.assert_allclose(tr.pose(t)[0], p, atol=1e-12)
    h = 1e-6
    v0 = (tr.pose(h)[0] - tr.pose(0)[0]) / h
    assert np.linalg.norm(v0) < 1e-5                     # at rest at the start (zero end tangents)
    for t in (4.0, 10.0):                                 # C1 at the inner waypoints
        left = (tr.pose(t)[0] - tr.pose(t - h)[0]) / h
        right = (tr.pose(t + h)[0] - tr.pose(t)[0]) / h
        np.testing.assert_allclose(left, right, atol=1e-4)
    # Catmull-Rom: the tangent at waypoint 1 is (p2 - p0) / (t2 - t0)
    np.testing.assert_allclose((tr.pose(4 + h)[0] - tr.pose(4 - h)[0]) / (2 * h), np.array([1, 2, -0.2]) / 10, atol=1e-6)


def test_closed_cubic_circle_is_round_and_repeats():
    tr = circle(repeat=2)
    assert tr.closed and tr.duration_s == pytest.approx(40.0)
    t = np.linspace(0, 40, 801)
    P, R = tr.sample(t)
    r = np.linalg.norm(P[:, :2], axis=1)
    assert np.max(np.abs(r - 0.3)) < 2e-4                 # 24 cubic pieces: within 0.2 mm of the circle
    np.testing.assert_allclose(tr.pose(7.3)[0], tr.pose(27.3)[0], atol=1e-12)   # the second pass = the first
    _, v, _ = tr.speeds()
    assert np.max(v) == pytest.approx(2 * np.pi * 0.3 / 20, rel=0.02)           # ~0.094 m/s all round (C1 seam)
    assert np.min(v) == pytest.approx(2 * np.pi * 0.3 / 20, rel=0.02)


def test_preview_is_r_at_t_plus_j_tau():
    tr = line()
    P, R = tr.preview(1.0, 0.15, 5)
    assert P.shape == (6, 3) and R.shape == (6, 3, 3)
    for j in range(6):
        p, Rj = tr.pose(1.0 + 0.15 * j)
        np.testing.assert_allclose(P[j], p)
        np.testing.assert_allclose(R[j], Rj)


def test_refused_at_load_time_with_one_line():
    with pytest.raises(ConfigError, match=r"leaves the box at t=3\.59 s: z=1\.431 m not in \[0\.4, 1\.43\]"):
        Trajectory([0, 5], [[0, 0, 1.0], [0, 0, 1.6]], [np.eye(3)] * 2, "linear").check(*BOX, LIMITS, "the box")
    with pytest.raises(ConfigError, match=r"needs 1 m/s at t=.*beyond the 0\.5 m/s"):
        Trajectory([0, 1], [[0, 0, 1.0], [1, 0, 1.0]], [np.eye(3)] * 2, "linear").check(*BOX, LIMITS)
    with pytest.raises(ConfigError, match=r"needs 2 rad/s of rotation"):
        Trajectory([0, 1], [[0, 0, 1], [0, 0, 1]], [np.eye(3), rot_z(2.0)], "linear").check(*BOX, LIMITS)
    with pytest.raises(ConfigError, match="times must increase"):
        Trajectory([0, 0], [[0, 0, 1]] * 2, [np.eye(3)] * 2)
    with pytest.raises(ConfigError, match="closed path"):
        Trajectory([0, 1], [[0, 0, 1], [0, 1, 1]], [np.eye(3)] * 2, repeat=2)
    with pytest.raises(ConfigError, match="not a rotation"):
        Trajectory([0, 1], [[0, 0, 1]] * 2, [np.eye(3), 2 * np.eye(3)])
    circle().check(*BOX, LIMITS)                           # within both: no error


def test_limits_from_the_robot_bound_what_U_gives():
    lim = TrajectoryLimits.from_robot(cached_robot("paper"))
    assert lim.max_speed_m_s > 0.6 * 0.127                 # at least the base alone (wheels at omega_max)
    assert lim.max_angular_speed_rad_s == pytest.approx(0.6 * 0.127 / (0.2225 + 0.2045) + 7 * 0.5, rel=1e-6)


def test_from_mapping_and_file(tmp_path):
    data = {"interpolation": "linear", "waypoints": [
        {"t_s": 0, "p_world_m": [0, 0, 1], "zyx_rad": [0, "pi/2", 0]},
        {"t_s": 10, "p_world_m": [1, 0, 1], "quat_xyzw": [0, 0, 0, 1]}]}
    tr = Trajectory.from_mapping(data, source="x.yaml: trajectory")
    np.testing.assert_allclose(tr.R_world_ee[0], rot_zyx(0, math.pi / 2, 0), atol=1e-12)
    f = tmp_path / "t.yaml"
    f.write_text("trajectory:\n  waypoints:\n    - {t_s: 1, p_world_m: [0, 0, 1], zyx_rad: [0, 0, 0]}\n"
                 "    - {t_s: 3, p_world_m: [0, 1, 1], zyx_rad: [0, 0, 0]}\n")
    assert load_trajectory(f).duration_s == pytest.approx(2.0)             # times from the first waypoint
    assert Trajectory.from_mapping({"file": "t.yaml"}, base_dir=tmp_path).duration_s == pytest.approx(2.0)
    assert load_trajectory(LAUNCH_DIR / "track_circle.yaml").repeat == 2                 # a launch file's planner's
    with pytest.raises(ConfigError, match=r"x: waypoints\[1\]: give exactly one of zyx_rad and quat_xyzw"):
        Trajectory.from_mapping({"waypoints": [data["waypoints"][0], {"t_s": 1, "p_world_m": [0, 0, 1]}]}, source="x")
    with pytest.raises(ConfigError, match="unknown key"):
        Trajectory.from_mapping({"waypoints": [], "speed": 1}, source="x")


@pytest.mark.parametrize("name", ["track_circle.yaml", "track_line.yaml"])
def test_shipped_trajectories_are_within_the_box_and_U(name):
    from mmpc.config import load_yaml

    data = load_yaml(LAUNCH_DIR / name)
    planner = data["nodes"]["planner"]["params"]
    tr = Trajectory.from_mapping(planner["trajectory"], source=name)
    tr.check(*BOX, TrajectoryLimits.from_robot(cached_robot("paper")))
    assert tr.repeat >= 2 and tr.closed                  # the errors are judged after the first pass


def test_path_round_trip_and_refusals():
    tr = circle(n=8)
    t0 = 5_000_000_000
    stamps = t0 + np.round(tr.t_s * 1e9).astype(np.int64)
    msg = codec.decode(codec.encode(path_msg(stamps, tr.p_world_ee, tr.R_world_ee)), "nav_msgs/msg/Path")
    back, start = trajectory_from_path(msg)
    assert start == t0
    np.testing.assert_allclose(back.t_s, tr.t_s, atol=1e-9)
    np.testing.assert_allclose(back.p_world_ee, tr.p_world_ee, atol=1e-12)
    np.testing.assert_allclose(back.R_world_ee, tr.R_world_ee, atol=1e-9)
    relative = path_msg(stamps - t0, tr.p_world_ee, tr.R_world_ee)
    assert trajectory_from_path(relative)[1] is None        # first stamp 0: from the next instant
    msg.poses[3].header.stamp = msg.poses[2].header.stamp
    with pytest.raises(MessageError, match="times must increase"):
        trajectory_from_path(msg)
    short = path_msg(stamps[:1], tr.p_world_ee[:1], tr.R_world_ee[:1])
    with pytest.raises(MessageError, match="at least 2"):
        trajectory_from_path(short)
