"""The estimator core (no zenoh): FK of the estimate against an independent pinocchio model
of the ground truth, snapshot stamps, rejection of bad joint states and fixes, staleness."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mmpc.estimator.core import Estimator, Rejection
from mmpc.estimator.ekf import wrap_angle
from mmpc.estimator.synthetic import PlanarTruthFK as PlanarTruth, joint_states, simulate_drive
from mmpc.model.pose import quat_from_rot, rot_z, rotation_angle
from mmpc.model.robot import cached_robot

SEC = 1_000_000_000
ROBOT = cached_robot("paper")


def fix_args(f, yaw_offset=0.0):
    """on_fix arguments for a synthetic fix: position, quaternion (x, y, z, w), covariance, frame."""
    return dict(stamp_ns=f.stamp_ns, position_xyz=[f.z[0], f.z[1], 0.0],
                quat_xyzw=quat_from_rot(rot_z(f.z[2] + yaw_offset)), frame_id="odom")


def feed(est: Estimator, drive, samples, on_snapshot=None):
    """Joint states and fixes in order of arrival (fix first at a tie)."""
    js = {s.stamp_ns: s for s in samples}
    for kind, s in drive.events():
        if kind == "fix":
            est.on_fix(**fix_args(s))
        else:
            j = js[s.stamp_ns]
            snap = est.on_joint_state(j.stamp_ns, j.names, j.position, j.velocity)
            if on_snapshot:
                on_snapshot(j, snap)


@pytest.fixture(scope="module")
def drive30():
    drive = simulate_drive(ROBOT.H, duration_s=30.0, seed=11, fix_latency_s=0.1)
    return drive, joint_states(drive, ROBOT.arm_joint_names, ROBOT.wheel_joint_names)


def test_ee_pose_equals_fk_of_the_ground_truth_within_the_localisation_error(drive30):
    drive, samples = drive30
    truth = PlanarTruth()
    est = Estimator(ROBOT)
    records = []
    feed(est, drive, samples, lambda j, snap: records.append((j, snap)))
    published = [(j, s) for j, s in records if s is not None]
    assert len(published) > len(records) - 25            # all but the first ~0.1 s (before the first fix)
    d2, angles = [], []
    for j, snap in published:
        assert snap.stamp_ns == j.stamp_ns                  # exactly the joint state's stamp
        np.testing.assert_array_equal(snap.q, j.q_true)
        p_true, R_true = truth.ee_pose(j.pose_true, j.q_true)
        e = snap.p_world_ee - p_true
        assert abs(e[2]) < 1e-9                             # the base pose does not move z
        d2.append(e[:2] @ np.linalg.solve(snap.p_world_ee_covariance[:2, :2], e[:2]))
        angles.append(rotation_angle(snap.R_world_ee, R_true))
        # the rotation error is the base yaw error alone: R_true^T R = Rz(yaw error) seen from ee
        yaw_err = abs(wrap_angle(snap.base_pose[2] - j.pose_true[2]))
        assert angles[-1] == pytest.approx(yaw_err, abs=1e-7)
    d2 = np.array(d2)
    # 2-dof squared Mahalanobis distances: 99.9 % below 13.8 when the covariance is right
    assert np.mean(d2 > 13.8) < 0.01
    assert 1.0 < np.mean(d2) < 3.0                           # E = 2 for a consistent filter (correlated samples)
    assert max(angles) < 3 * math.radians(0.5)


def test_snapshot_fields_are_consistent(drive30):
    drive, samples = drive30
    est = Estimator(ROBOT)
    feed(est, drive, samples)
    snap = est.snapshot()
    j = samples[-1]
    assert snap.stamp_ns == j.stamp_ns
    p, R = ROBOT.fk_world_ee(snap.base_pose, snap.q)
    np.testing.assert_allclose(snap.p_world_ee, p)
    np.testing.assert_allclose(snap.theta_world_ee, R.reshape(9, order="F"))
    np.testing.assert_allclose(snap.wheel_speed_rad_s, j.velocity[7:])
    np.testing.assert_allclose(snap.base_twist, np.linalg.pinv(ROBOT.H) @ j.velocity[7:])
    assert np.all(np.linalg.eigvalsh(snap.base_covariance) > 0)


def _started(n_seconds=2.0, seed=12):
    drive = simulate_drive(ROBOT.H, duration_s=n_seconds, seed=seed, fix_latency_s=0.1)
    samples = joint_states(drive, ROBOT.arm_joint_names, ROBOT.wheel_joint_names)
    est = Estimator(ROBOT)
    feed(est, drive, samples)
    assert est.snapshot() is not None and not est.stale
    return est, samples[-1]


def test_joint_states_in_another_order_are_mapped_by_name():
    est, last = _started()
    perm = np.random.default_rng(0).permutation(len(last.names))
    names = tuple(np.array(last.names)[perm])
    snap = est.on_joint_state(last.stamp_ns + 10_000_000, names, last.position[perm], last.velocity[perm])
    np.testing.assert_array_equal(snap.q, last.q_true)
    np.testing.assert_array_equal(snap.wheel_speed_rad_s, last.velocity[7:])


@pytest.mark.parametrize("mutate, reason", [
    (lambda n, p, v, t: (n[:-1], p[:-1], v[:-1], t), Rejection.JOINT_COUNT),
    (lambda n, p, v, t: (n[:-1] + ("wam_j8",), p, v, t), Rejection.JOINT_NAMES),
    (lambda n, p, v, t: (n[:-1] + (n[0],), p, v, t), Rejection.JOINT_NAMES),
    (lambda n, p, v, t: (n, p, v[:-1], t), Rejection.LENGTHS),
    (lambda n, p, v, t: (n, p, np.array([]), t), Rejection.LENGTHS),
    (lambda n, p, v, t: (n, np.where(np.arange(p.size) == 3, np.nan, p), v, t), Rejection.NON_FINITE),
    (lambda n, p, v, t: (n, p, np.where(np.arange(v.size) == 9, np.inf, v), t), Rejection.NON_FINITE),
    (lambda n, p, v, t: (n, p, v, t - 10_000_000), Rejection.STAMP),
    (lambda n, p, v, t: (n, p, v, t - 20_000_000), Rejection.STAMP),
])
def test_bad_joint_states_are_rejected_counted_and_change_nothing(mutate, reason):
    est, last = _started()
    before = est.snapshot()
    names, pos, vel, stamp = mutate(last.names, last.position.copy(), last.velocity.copy(), last.stamp_ns)
    assert est.on_joint_state(stamp, names, pos, vel) is None
    assert est.rejections[reason] == 1 and sum(est.rejections.values()) == 1
    assert est.snapshot() is before
    status = est.status(rejected_before=0)
    assert status["level"] == "WARN" and status["values"]["rejected " + reason] == "1"
    assert est.rejected_total() == 1
    assert est.status(rejected_before=est.rejected_total())["level"] == "OK"   # warned once, not every cycle
    # the next good sample is processed normally
    assert est.on_joint_state(last.stamp_ns + 10_000_000, last.names, last.position, last.velocity) is not None


def test_bad_fixes_are_rejected():
    est, last = _started()
    t = last.stamp_ns - 50_000_000
    assert est.on_fix(t, [0, 0, 0], [0, 0, 0, 1], frame_id="map").startswith("rejected")
    assert est.on_fix(t, [np.nan, 0, 0], [0, 0, 0, 1], frame_id="odom").startswith("rejected")
    assert est.on_fix(t, [0, 0, 0], [0, 0, 0, 0], frame_id="odom").startswith("rejected")
    assert est.on_fix(t - 5 * SEC, [0, 0, 0], [0, 0, 0, 1], frame_id="odom") == "too_old"
    far = last.pose_true + [2.0, 0.0, 0.0]
    assert est.on_fix(t, [far[0], far[1], 0], quat_from_rot(rot_z(far[2])), frame_id="odom") == "rejected"
    for reason in (Rejection.FIX_FRAME, Rejection.FIX_NON_FINITE, Rejection.FIX_QUATERNION, Rejection.FIX_TOO_OLD):
        assert est.rejections[reason] == 1, reason
    assert est.status()["values"]["rejected " + Rejection.FIX_GATED] == "1"


def test_fix_covariance_from_the_message_is_used_when_valid():
    est, last = _started()
    P_before = est.snapshot().base_covariance
    cov = np.zeros((6, 6))
    cov[0, 0] = cov[1, 1] = 1e-8           # a much better fix than the default 1 cm
    cov[5, 5] = 1e-8
    t = last.stamp_ns - 5_000_000
    assert est.on_fix(t, [last.pose_true[0], last.pose_true[1], 0], quat_from_rot(rot_z(last.pose_true[2])),
                      covariance_6x6=cov.reshape(-1), frame_id="odom") == "accepted"
    snap = est.on_joint_state(last.stamp_ns + 10_000_000, last.names, last.position, last.velocity)
    assert snap.base_covariance[0, 0] < 1e-7 < P_before[0, 0]    # + 15 ms of slip: 1.5e-8
    assert est.fix_covariance_fallbacks == 0
    est.on_fix(t + 1_000_000, [0, 0, 0], [0, 0, 0, 1], covariance_6x6=[-1.0] * 36, frame_id="odom")
    assert est.fix_covariance_fallbacks == 1


def test_a_short_joint_state_gap_is_integrated_across():
    est, last = _started()
    t = last.stamp_ns + int(0.8 * est.params.joint_states_timeout_s * SEC)
    assert not est.check_stale(t)
    snap = est.on_joint_state(t, last.names, last.position, last.velocity)
    assert snap is not None and snap.stamp_ns == t
    # held over the gap: the twist of the sample that ends it (eq. 1 at the mid yaw)
    u = np.linalg.pinv(ROBOT.H) @ last.velocity[7:]
    assert np.linalg.norm(snap.base_twist - u) < 1e-12


def test_joint_states_silent_makes_stale_and_the_stream_returning_recovers():
    est, last = _started()
    timeout_ns = int(est.params.joint_states_timeout_s * SEC)
    assert not est.check_stale(last.stamp_ns + timeout_ns - 1)
    assert est.check_stale(last.stamp_ns + timeout_ns + 1)
    assert est.snapshot() is None
    status = est.status()
    assert status["level"] == "ERROR" and "joint_states silent" in status["message"]
    # the stream returns: after a gap this long the base pose is re-initialised by the next fix
    t = last.stamp_ns + timeout_ns + 10_000_000
    assert est.on_joint_state(t, last.names, last.position, last.velocity) is None
    assert "waiting for a fix" in est.status()["message"]
    est.on_fix(t, [1.0, 2.0, 0.0], quat_from_rot(rot_z(0.5)), frame_id="odom")
    snap = est.on_joint_state(t + 10_000_000, last.names, last.position, last.velocity)
    assert snap is not None and snap.stamp_ns == t + 10_000_000 and not est.stale
    np.testing.assert_allclose(snap.base_pose, [1.0, 2.0, 0.5], atol=2e-3)
    assert est.status(est.rejected_total())["level"] == "OK" and est.stale_episodes == 1


def test_stale_and_fresh_are_the_cores_events_and_each_change_makes_a_report_due():
    est = Estimator(ROBOT)
    assert est.report_due                                    # nothing reported yet
    assert est.report()["level"] == "WARN" and not est.report_due
    est, last = _started()
    assert est.take_events() == []                           # starting is no stale episode, its end no "fresh"
    assert est.report_due                                    # the staleness changed since the (absent) last report
    assert est.report()["level"] == "OK" and not est.report_due
    timeout_ns = int(est.params.joint_states_timeout_s * SEC)
    est.check_stale(last.stamp_ns + timeout_ns + 1)
    (kind, detail), = est.take_events()
    assert kind == "stale" and detail.startswith("joint_states silent for")
    assert est.report_due and est.report()["level"] == "ERROR" and not est.report_due
    est.check_stale(last.stamp_ns + timeout_ns + 2)
    assert est.take_events() == [] and not est.report_due      # still stale: announced once
    t = last.stamp_ns + timeout_ns + 10_000_000
    est.on_joint_state(t, last.names, last.position, last.velocity)
    est.on_fix(t, [1.0, 2.0, 0.0], quat_from_rot(rot_z(0.5)), frame_id="odom")
    assert est.on_joint_state(t + 10_000_000, last.names, last.position, last.velocity) is not None
    assert est.take_events() == [("fresh", "")] and est.report_due
    assert est.report()["level"] == "OK"
    # a rejection after an OK report: due at once, WARN once, then OK again
    assert est.on_joint_state(t, last.names, last.position, last.velocity) is None     # stamp not after
    assert est.report_due and est.report()["level"] == "WARN"
    assert est.on_joint_state(t, last.names, last.position, last.velocity) is None
    assert not est.report_due                                # after a WARN the periodic report says it
    assert est.report()["message"] == "running; 1 input(s) rejected since the last report"
    assert est.report()["level"] == "OK" and not est.report_due
    assert est.stale_episodes == 1


def test_after_a_long_silence_both_streams_are_reported():
    est, last = _started()
    t = last.stamp_ns + 3 * SEC
    assert est.check_stale(t)
    assert "joint_states silent for 3.00 s" in est.status()["message"]
    assert est.on_joint_state(t, last.names, last.position, last.velocity) is None
    message = est.status()["message"]
    assert "base_pose_fix silent for 3.00 s" in message and "waiting for a fix" in message


def test_fixes_silent_makes_stale_and_their_return_recovers():
    est, last = _started()
    timeout_s = est.params.fix_timeout_s
    t = last.stamp_ns
    while True:                                  # joint states go on, fixes stop
        t += 10_000_000
        snap = est.on_joint_state(t, last.names, last.position, last.velocity)
        if snap is None:
            break
    assert "base_pose_fix silent" in est.status()["message"]
    assert timeout_s * SEC - 200_000_000 < t - last.stamp_ns <= timeout_s * SEC + 10_000_000
    x, y, yaw = est.ekf.estimate()[0]
    est.on_fix(t - 50_000_000, [x, y, 0.0], quat_from_rot(rot_z(yaw)), frame_id="odom")
    assert est.on_joint_state(t + 10_000_000, last.names, last.position, last.velocity) is not None


def test_starting_is_a_warning_not_a_stale_episode():
    est = Estimator(ROBOT)
    assert est.check_stale(SEC)
    st = est.status()
    assert st["level"] == "WARN" and st["message"].startswith("starting: no joint state yet")
    assert est.stale_episodes == 0 and est.snapshot() is None


def test_a_joint_state_stamped_ahead_of_the_clock_is_refused_and_the_real_ones_go_on():
    est, last = _started()
    now = last.stamp_ns + 10_000_000
    max_future_ns = int(est.params.max_future_s * SEC)
    js = (last.names, last.position, last.velocity)
    assert est.on_joint_state(now + 1000 * SEC, *js, received_ns=now) is None
    assert est.on_joint_state(now + max_future_ns + 1, *js, received_ns=now) is None   # just beyond
    assert est.rejections[Rejection.FUTURE] == 2 and sum(est.rejections.values()) == 2
    status = est.status(rejected_before=0)
    assert status["level"] == "WARN" and status["values"]["rejected " + Rejection.FUTURE] == "2"
    # the real stream is not "before the previous one": the refused stamps were not remembered
    for k in range(5):
        snap = est.on_joint_state(now + k * 10_000_000, *js, received_ns=now + k * 10_000_000)
        assert snap is not None and snap.stamp_ns == now + k * 10_000_000
    # a lockstep sample pulled before its instant's clock (up to ~2 tau ahead) still passes
    t = now + 50_000_000
    assert est.on_joint_state(t, *js, received_ns=t - max_future_ns) is not None
    assert est.status()["values"]["joint_states_max_lead_s"] == f"{est.params.max_future_s:.4f}"
    assert est.rejections[Rejection.STAMP] == 0


def test_a_fix_stamped_ahead_of_the_clock_is_refused_and_cannot_hide_the_fixes_silence():
    est, last = _started()
    x, y, yaw = est.ekf.estimate()[0]
    t = last.stamp_ns
    assert est.on_fix(t + 100 * SEC, [x, y, 0.0], quat_from_rot(rot_z(yaw)), frame_id="odom",
                      now_ns=t) == "rejected: future"
    assert est.rejections[Rejection.FIX_FUTURE] == 1
    assert "rejected " + Rejection.FIX_FUTURE in est.status()["values"]
    # joint states go on, fixes do not: stale after fix_timeout_s as if the future fix never came
    while (est.on_joint_state(t + 10_000_000, last.names, last.position, last.velocity,
                                      received_ns=t + 10_000_000)) is not None:
        t += 10_000_000
    assert "base_pose_fix silent" in est.status()["message"]
    assert t - last.stamp_ns <= est.params.fix_timeout_s * SEC


def test_a_time_base_jumping_back_restarts_the_filter_and_the_stream_recovers():
    """A restarted lockstep plant: a new publisher whose stamps start again at 0."""
    est, last = _started()
    n = est.params.reset_after_backwards
    js = (last.names, last.position, last.velocity)
    t0 = 10_000_000
    for k in range(n - 1):              # refused as before: one late sample is not a new time base
        assert est.on_joint_state(t0 + k * 10_000_000, *js, source=b"plant2") is None
    assert est.rejections[Rejection.STAMP] == n - 1 and est.time_base_resets == 0
    assert est.take_events() == []
    t = t0 + (n - 1) * 10_000_000
    assert est.on_joint_state(t, *js, source=b"plant2") is None   # the n-th in a row: restart
    assert est.time_base_resets == 1 and "new time base" in est.last_reset
    # said once, to the node; the restarted filter waits for a fix: a stale episode
    assert est.take_events() == [("reset", est.last_reset), ("stale", "no pose fix yet")] and est.take_events() == []
    assert est.stale and "no pose fix yet" in est.status()["message"]
    assert est.status()["values"]["time_base_resets"] == "1"
    # the new time base's fixes are fused (not "too old"), the pose is the new one
    assert est.on_fix(t - 5_000_000, [1.0, 2.0, 0.0], quat_from_rot(rot_z(0.5)), frame_id="odom") == "init"
    snap = est.on_joint_state(t + 10_000_000, *js, source=b"plant2")
    assert snap is not None and snap.stamp_ns == t + 10_000_000 and not est.stale
    np.testing.assert_allclose(snap.base_pose, [1.0, 2.0, 0.5], atol=2e-3)


def test_late_samples_between_real_ones_or_out_of_order_never_restart_the_filter():
    est, last = _started()
    n = est.params.reset_after_backwards
    js = (last.names, last.position, last.velocity)
    t = last.stamp_ns
    for k in range(3 * n):              # a rogue publisher's old stamps interleaved with the real stream
        assert est.on_joint_state(1_000_000 + k, *js, source=b"rogue") is None
        t += 10_000_000
        assert est.on_joint_state(t, *js, source=b"plant") is not None
    for k in range(3 * n):              # behind, but not in order among themselves: not a clock
        assert est.on_joint_state(t - 1_000_000 * (k + 1), *js, source=b"rogue") is None
    for k in range(3 * n):              # behind and in order, but from alternating publishers
        assert est.on_joint_state(1_000_000 + k, *js, source=(b"a", b"b")[k % 2]) is None
    assert est.time_base_resets == 0 and est.rejections[Rejection.STAMP] == 9 * n
    assert est.on_joint_state(t + 10_000_000, *js, source=b"plant") is not None
