"""The base-pose EKF on synthetic drives: accuracy, consistency, late fixes, gating, gaps.

Consistency bounds (stated once, used below), both 95 % two-sided chi-square intervals:
- NEES (normalised estimation error squared, 3 dof): sampled every 15 s of each 60 s drive
  over M independent drives. The error's correlation time is a few seconds (the filter's
  gain on a fix is ~0.03 at steady state), so samples 15 s apart are independent and
  n * mean(NEES) ~ chi2(3 n).
- NIS (normalised innovation squared of each fix, 3 dof): the innovations of a consistent
  filter are white, so over all n fixes of the drives n * mean(NIS) ~ chi2(3 n).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from mmpc.estimator.chi2 import chi2_cdf, chi2_ppf
from mmpc.estimator.ekf import BasePoseEKF, FixDecision, predict_pose, wrap_angle
from mmpc.estimator.odometry import WheelOdometry
from mmpc.estimator.params import EstimatorParams, SensorNoise
from mmpc.estimator.synthetic import se2_step, simulate_drive
from mmpc.model.mecanum import twist_from_wheels, wheel_map

H = wheel_map(0.127, 0.2225, 0.2045)
PARAMS = EstimatorParams()
NOISE = PARAMS.noise
SEC = 1_000_000_000


def pose_error(x: np.ndarray, truth: np.ndarray) -> np.ndarray:
    e = np.asarray(x, float) - truth
    e[2] = wrap_angle(e[2])
    return e


def run(drive, ekf: BasePoseEKF | None = None, on_step=None, on_fix=None) -> BasePoseEKF:
    """Feed a drive to a filter in arrival order; call on_step(sample, x, P) after each odometry step."""
    ekf = ekf or BasePoseEKF(PARAMS)
    odo = WheelOdometry(H, ekf.params.noise)
    for kind, s in drive.events():
        if kind == "fix":
            decision, d2 = ekf.add_fix(s.stamp_ns, s.z)
            if on_fix:
                on_fix(s, decision, d2)
        else:
            ekf.predict(s.stamp_ns, *odo.twist(s.omega_rad_s))
            est = ekf.estimate()
            if on_step and est is not None:
                on_step(s, *est)
    return ekf


# ------------------------------------------------------------------ building blocks
def test_chi2_matches_tabulated_quantiles():
    assert chi2_ppf(0.95, 1) == pytest.approx(3.841458820694124, rel=1e-9)
    assert chi2_ppf(0.999, 3) == pytest.approx(16.26623619623813, rel=1e-9)
    assert chi2_ppf(0.975, 10) == pytest.approx(20.483177350807395, rel=1e-9)
    assert chi2_ppf(0.025, 200) == pytest.approx(162.72798, rel=1e-6)
    assert chi2_cdf(2.0, 2) == pytest.approx(1.0 - math.exp(-1.0), rel=1e-12)   # closed form for 2 dof


def test_prediction_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    Q = np.zeros((3, 3))
    for _ in range(5):
        x, u, dt = rng.normal(size=3), rng.normal(size=3) * [0.1, 0.1, 0.3], 0.15
        P0 = np.zeros((3, 3))
        # F, G are read back from the covariance: P+ = F e_i e_i^T F^T with P = e_i e_i^T, etc.
        f = lambda xx, uu: predict_pose(xx, P0, uu, np.zeros((3, 3)), dt, Q)[0]  # noqa: E731
        F_fd = np.column_stack([(f(x + h, u) - f(x - h, u)) / 2e-6 for h in np.eye(3) * 1e-6])
        G_fd = np.column_stack([(f(x, u + h) - f(x, u - h)) / 2e-6 for h in np.eye(3) * 1e-6])
        for i in range(3):
            ei = np.outer(np.eye(3)[i], np.eye(3)[i])
            _, PF = predict_pose(x, ei, u, np.zeros((3, 3)), dt, Q)
            _, PG = predict_pose(x, np.zeros((3, 3)), u, ei, dt, Q)
            np.testing.assert_allclose(PF, np.outer(F_fd[:, i], F_fd[:, i]), atol=1e-8)
            np.testing.assert_allclose(PG, np.outer(G_fd[:, i], G_fd[:, i]), atol=1e-8)


def test_prediction_is_second_order_against_the_exact_se2_motion():
    x0, u = np.array([0.3, -0.2, 1.0]), np.array([0.07, -0.04, 0.17])
    errors = []
    for dt in (0.1, 0.05):
        x, _ = predict_pose(x0, np.zeros((3, 3)), u, np.zeros((3, 3)), dt, np.zeros((3, 3)))
        errors.append(np.linalg.norm(pose_error(x, se2_step(x0, u, dt))))
    assert errors[1] < errors[0] / 7.0          # halving dt cuts the error by ~8: third-order local error


def test_wheel_odometry_twist_and_covariance():
    odo = WheelOdometry(H, NOISE)
    u_true = np.array([0.05, -0.03, 0.1])
    omega = H @ u_true
    u, Sigma_u = odo.twist(omega)
    np.testing.assert_allclose(u, twist_from_wheels(H, omega), atol=1e-12)
    np.testing.assert_allclose(u, u_true, atol=1e-12)
    rng = np.random.default_rng(2)
    samples = omega * (1.0 + NOISE.wheel_speed_rel_std * rng.normal(size=(40000, 4)))
    u_samples = np.array([odo.twist(w)[0] for w in samples])
    np.testing.assert_allclose(np.cov(u_samples.T), Sigma_u, rtol=0.05, atol=1e-12)


# ------------------------------------------------------------------ accuracy and consistency
def test_sixty_second_drive_beats_the_raw_fixes():
    errors, raw = [], []
    drive = simulate_drive(H, duration_s=60.0, seed=7)
    ekf = run(drive, on_step=lambda s, x, P: errors.append(pose_error(x, s.pose_true)))
    errors = np.array(errors)
    raw = np.array([pose_error(f.z, f.pose_true) for f in drive.fixes])
    rms_xy = math.sqrt(np.mean(errors[:, :2] ** 2))
    rms_yaw = math.sqrt(np.mean(errors[:, 2] ** 2))
    assert len(errors) > 5900 and ekf.counts[FixDecision.ACCEPTED] > 590
    assert rms_xy < NOISE.fix_position_std_m                        # the criterion
    assert rms_yaw < NOISE.fix_yaw_std_rad
    assert rms_xy < math.sqrt(np.mean(raw[:, :2] ** 2)) / 3.0       # well below the raw fixes
    assert rms_yaw < math.sqrt(np.mean(raw[:, 2] ** 2)) / 3.0


def test_covariance_is_consistent_nees_and_nis_within_chi2_bounds():
    n_runs, nees, nis = 10, [], []
    for seed in range(n_runs):
        drive = simulate_drive(H, duration_s=60.0, seed=100 + seed)
        t0 = drive.odom[0].stamp_ns

        def on_step(s, x, P):
            if s.stamp_ns > t0 and (s.stamp_ns - t0) % (15 * SEC) == 0:
                e = pose_error(x, s.pose_true)
                nees.append(float(e @ np.linalg.solve(P, e)))

        run(drive, on_step=on_step, on_fix=lambda s, dec, d2: nis.append(d2) if np.isfinite(d2) else None)
    for name, values in (("NEES", nees), ("NIS", nis)):
        n = len(values)
        lo, hi = chi2_ppf(0.025, 3 * n) / n, chi2_ppf(0.975, 3 * n) / n
        assert lo < np.mean(values) < hi, f"{name} mean {np.mean(values):.3f} over {n} outside [{lo:.3f}, {hi:.3f}]"
    assert len(nees) == 4 * n_runs and len(nis) > 5900


def test_an_overconfident_filter_fails_the_same_nees_bound():
    """The bound can fail: a filter told the fixes are 4x better than they are is inconsistent."""
    bad = EstimatorParams(noise=SensorNoise(fix_position_std_m=0.0025, fix_yaw_std_rad=NOISE.fix_yaw_std_rad / 4))
    nees = []

    def on_step(s, x, P):
        if s.stamp_ns % (10 * SEC) == 0:
            e = pose_error(x, s.pose_true)
            nees.append(float(e @ np.linalg.solve(P, e)))

    for seed in range(3):
        run(simulate_drive(H, duration_s=30.0, seed=200 + seed), BasePoseEKF(bad), on_step=on_step)
    n = len(nees)
    assert np.mean(nees) > chi2_ppf(0.975, 3 * n) / n


# ------------------------------------------------------------------ late fixes
def _final(ekf: BasePoseEKF):
    x, P = ekf.estimate()
    return x, P


def test_late_fixes_give_exactly_the_on_time_filter():
    late = simulate_drive(H, duration_s=20.0, seed=3, fix_latency_s=0.25)
    on_time = simulate_drive(H, duration_s=20.0, seed=3, fix_latency_s=0.0)   # same draws, no latency
    assert all(np.array_equal(a.z, b.z) for a, b in zip(late.fixes, on_time.fixes))
    ekf_late, ekf_now = run(late), run(on_time)   # run() delivers every fix, the last ones after the drive
    (x1, P1), (x2, P2) = _final(ekf_late), _final(ekf_now)
    np.testing.assert_allclose(x1, x2, atol=1e-12)
    np.testing.assert_allclose(P1, P2, rtol=1e-9, atol=1e-18)
    assert ekf_late.counts == ekf_now.counts
    assert ekf_late.replayed_events > 20 * len(late.fixes)   # it did re-run the filter


def test_fixes_between_odometry_samples_and_out_of_order():
    """Fixes stamped between joint states, arriving shuffled, still give the on-time filter."""
    params = EstimatorParams(gate_probability=0.999999)
    drive = simulate_drive(H, duration_s=10.0, seed=4, fix_latency_s=0.0)
    odo = WheelOdometry(H, NOISE)
    rng = np.random.default_rng(5)
    offsets = rng.integers(1, 9_999_999, size=len(drive.fixes))     # ns after the joint state
    fixes = [(f.stamp_ns + int(o), f.z) for f, o in zip(drive.fixes, offsets)]
    # on time: each fix given as soon as odometry passes it
    ref = BasePoseEKF(params)
    # late and shuffled: fixes arrive in blocks of 4, reversed, 0.3 s late
    late = BasePoseEKF(params)
    queue = sorted(fixes)
    blocks = [queue[i:i + 4][::-1] for i in range(0, len(queue), 4)]
    delivered = 0
    for s in drive.odom:
        u, Sigma_u = odo.twist(s.omega_rad_s)
        ref.predict(s.stamp_ns, u, Sigma_u)
        late.predict(s.stamp_ns, u, Sigma_u)
        for t, z in fixes:
            if s.stamp_ns - 10_000_000 < t <= s.stamp_ns:
                ref.add_fix(t, z)
        while delivered < len(blocks) and blocks[delivered][0][0] + 300_000_000 <= s.stamp_ns:
            for t, z in blocks[delivered]:
                late.add_fix(t, z)
            delivered += 1
    for block in blocks[delivered:]:
        for t, z in block:
            late.add_fix(t, z)
    (x1, P1), (x2, P2) = _final(late), _final(ref)
    np.testing.assert_allclose(x1, x2, atol=1e-12)
    np.testing.assert_allclose(P1, P2, rtol=1e-9, atol=1e-18)


def test_delay_compensation_matters():
    """Fusing a 0.2 s old fix as if it were current biases the estimate: its errors exceed
    the NEES bound that the compensating filter meets, and its yaw error is several times larger."""
    results = {}
    for compensate in (True, False):
        errors, nees = [], []

        def on_step(s, x, P):
            e = pose_error(x, s.pose_true)
            errors.append(e)
            if s.stamp_ns % (5 * SEC) == 0:
                nees.append(float(e @ np.linalg.solve(P, e)))

        for seed in range(2):
            run(simulate_drive(H, duration_s=60.0, seed=300 + seed, fix_latency_s=0.2),
                BasePoseEKF(PARAMS, compensate_delay=compensate), on_step=on_step)
        results[compensate] = (np.array(errors), np.array(nees))
    (e_ok, nees_ok), (e_naive, nees_naive) = results[True], results[False]
    rms = lambda e, cols: math.sqrt(np.mean(e[:, cols] ** 2))  # noqa: E731
    assert rms(e_naive, [2]) > 3.0 * rms(e_ok, [2])
    assert rms(e_naive, [0, 1]) > rms(e_ok, [0, 1])
    n = len(nees_naive)
    assert np.mean(nees_naive) > chi2_ppf(0.975, 3 * n) / n
    assert np.mean(nees_ok) < chi2_ppf(0.975, 3 * n) / n


def test_fix_newer_than_odometry_waits_and_too_old_fix_is_dropped():
    ekf = BasePoseEKF(PARAMS)
    Sigma0 = np.zeros((3, 3))
    ekf.predict(1 * SEC, np.zeros(3), Sigma0)
    assert ekf.add_fix(1 * SEC + 5_000_000, [1.0, 2.0, 0.1])[0] == FixDecision.PENDING
    assert ekf.estimate() is None
    ekf.predict(1 * SEC + 10_000_000, np.array([0.1, 0.0, 0.0]), Sigma0)
    x, P = ekf.estimate()
    # initialised at the fix's stamp, then 5 ms of the twist (0.1 m/s forward) at yaw 0.1
    np.testing.assert_allclose(x, [1.0 + 0.0005 * math.cos(0.1), 2.0 + 0.0005 * math.sin(0.1), 0.1], atol=1e-12)
    assert ekf.add_fix(1 * SEC + 5_000_000, [1.0, 2.0, 0.1])[0] == FixDecision.DUPLICATE
    for k in range(2, 200):                                   # 2 s of odometry: the history is 1 s
        ekf.predict(1 * SEC + k * 10_000_000, np.zeros(3), Sigma0)
    assert ekf.add_fix(1 * SEC + 20_000_000, [1.0, 2.0, 0.1])[0] == FixDecision.TOO_OLD
    assert ekf.counts[FixDecision.TOO_OLD] == 1 and ekf.counts[FixDecision.DUPLICATE] == 1


# ------------------------------------------------------------------ gating, resets, gaps
def test_outlier_fix_is_gated_and_the_estimate_kept():
    drive = simulate_drive(H, duration_s=5.0, seed=8, fix_latency_s=0.0)
    ekf = run(drive)
    before = _final(ekf)
    decision, d2 = ekf.add_fix(drive.odom[-1].stamp_ns - 5_000_000, drive.odom[-1].pose_true + [0.3, 0.0, 0.0])
    assert decision == FixDecision.REJECTED and d2 > ekf.gate_d2
    np.testing.assert_allclose(_final(ekf)[0], before[0], atol=1e-12)
    assert ekf.counts[FixDecision.REJECTED] >= 1


def test_kidnapped_robot_is_relocalised_after_repeated_rejections():
    drive = simulate_drive(H, duration_s=4.0, seed=9, fix_latency_s=0.0)
    ekf = run(drive)
    odo = WheelOdometry(H, NOISE)
    t = drive.odom[-1].stamp_ns
    moved = np.array([5.0, -3.0, 2.0])                      # carried away while the wheels stood still
    n = PARAMS.reset_after_rejections
    for k in range(1, n + 3):
        t += 100_000_000
        ekf.predict(t, *odo.twist(np.zeros(4)))
        decision, _ = ekf.add_fix(t, moved)
        expected = FixDecision.REJECTED if k <= n else (FixDecision.RESET if k == n + 1 else FixDecision.ACCEPTED)
        assert decision == expected, k
    np.testing.assert_allclose(_final(ekf)[0], moved, atol=1e-9)


def test_odometry_gap_waits_for_the_next_fix():
    ekf = BasePoseEKF(PARAMS)
    Z = np.zeros((3, 3))
    ekf.predict(SEC, np.zeros(3), Z)
    ekf.add_fix(SEC, [0.0, 0.0, 0.0])
    assert ekf.initialized
    ekf.predict(SEC + int(PARAMS.max_odom_gap_s * SEC) + 1, np.zeros(3), Z)  # joint states were lost
    assert not ekf.initialized and ekf.estimate() is None
    ekf.add_fix(SEC + int(PARAMS.max_odom_gap_s * SEC) + 1, [1.0, 1.0, 1.0])
    np.testing.assert_allclose(_final(ekf)[0], [1.0, 1.0, 1.0])
    assert ekf.counts[FixDecision.INIT] == 2
