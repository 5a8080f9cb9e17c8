"""Extended Kalman filter of the base pose (x_m, y_m, yaw_rad) with late pose fixes.

Prediction (odometry): the paper's base model, eq. (1), x+ = x + tau R_b(yaw) u, driven by
the base twist u measured through the wheels (u = H^+ omega, least squares through eq. 2).
Departure from eq. (1): the rotation is taken at the interval's mid yaw,
yaw + tau u3 / 2 (second-order accurate; eq. 1's Euler step drifts by tau^2 |u| u3 / 2 a step).
The input noise Sigma_u enters through G = d x+ / d u, the base's slip as a random walk
(``SensorNoise.slip_*``), so P+ = F P F^T + G Sigma_u G^T + Q_slip tau.

Correction (pose fix z = (x, y, yaw), h(x) = x): innovation nu = z - x (yaw wrapped),
S = P + R_fix, squared Mahalanobis distance d2 = nu^T S^-1 nu; accepted when d2 is below the
chi-square quantile of ``gate_probability`` with 3 degrees of freedom, then Joseph-form
update. Too many rejections in a row re-initialise the filter from the next fix.

Late fixes, handled exactly: the filter keeps every odometry input and every fix of the
last ``history_s`` seconds as a time-ordered list of events, with the state and covariance
after each. A fix is inserted at its own stamp, the interval that contains it is split (the
twist of the odometry sample that ends the interval holds over all of it), and the filter
re-runs from there to the newest odometry sample. The result equals, to rounding, the filter
that would have received the fix on time (tests/test_estimator_ekf.py checks this); a fix
newer than the newest odometry waits until odometry passes it; a fix older than the history
is dropped as ``too_old``. A fix's gate decision is made once, when it is first fused, and
kept on re-runs.
"""
from __future__ import annotations

import bisect
import dataclasses
import math

import numpy as np

from mmpc.estimator.chi2 import chi2_ppf
from mmpc.estimator.params import EstimatorParams

__all__ = ["BasePoseEKF", "FixDecision", "wrap_angle", "predict_pose"]

NS = 1e-9


def wrap_angle(a: float) -> float:
    """Angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def predict_pose(x: np.ndarray, P: np.ndarray, u: np.ndarray, Sigma_u: np.ndarray, dt_s: float,
                 Q_slip_per_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One prediction of eq. (1) at the mid yaw: the pose and covariance after ``dt_s``."""
    u1, u2, u3 = float(u[0]), float(u[1]), float(u[2])
    yaw_mid = x[2] + 0.5 * dt_s * u3
    c, s = math.cos(yaw_mid), math.sin(yaw_mid)
    dx_dyaw = -s * u1 - c * u2          # d/dyaw of (c u1 - s u2)
    dy_dyaw = c * u1 - s * u2           # d/dyaw of (s u1 + c u2)
    x_new = np.array([x[0] + dt_s * (c * u1 - s * u2),
                      x[1] + dt_s * (s * u1 + c * u2),
                      wrap_angle(x[2] + dt_s * u3)])
    F = np.array([[1.0, 0.0, dt_s * dx_dyaw],
                  [0.0, 1.0, dt_s * dy_dyaw],
                  [0.0, 0.0, 1.0]])
    G = dt_s * np.array([[c, -s, 0.5 * dt_s * dx_dyaw],
                         [s, c, 0.5 * dt_s * dy_dyaw],
                         [0.0, 0.0, 1.0]])
    P_new = F @ P @ F.T + G @ Sigma_u @ G.T + Q_slip_per_s * dt_s
    return x_new, 0.5 * (P_new + P_new.T)


class FixDecision:
    """What became of a fix (strings, so they read well in diagnostics)."""

    PENDING = "pending"        # newer than the newest odometry: fused once odometry passes it
    INIT = "init"              # initialised the filter (first fix, or after an odometry gap)
    ACCEPTED = "accepted"
    REJECTED = "rejected"      # failed the Mahalanobis gate
    RESET = "reset"            # failed the gate after too many rejections: re-initialised
    TOO_OLD = "too_old"        # older than the history
    DUPLICATE = "duplicate"    # a fix with this stamp is already known


@dataclasses.dataclass(slots=True)
class _Odom:
    stamp_ns: int
    u: np.ndarray
    Sigma_u: np.ndarray
    gap: bool                      # the interval before it is too long to integrate over
    x: np.ndarray | None = None    # state after the event (None: not initialised)
    P: np.ndarray | None = None

    order = 0                      # an odometry sample goes before a fix of the same stamp


@dataclasses.dataclass(slots=True)
class _Fix:
    stamp_ns: int
    z: np.ndarray
    R: np.ndarray
    decision: str | None = None
    d2: float = float("nan")
    x: np.ndarray | None = None
    P: np.ndarray | None = None

    order = 1


@dataclasses.dataclass(frozen=True, slots=True)
class _Checkpoint:
    stamp_ns: int
    x: np.ndarray | None
    P: np.ndarray | None


class BasePoseEKF:
    """The base-pose filter with its history of events (see the module docstring).

    ``compensate_delay=False`` fuses each fix as if it had been taken at the newest odometry
    stamp: the naive filter, kept only to show what the delay compensation is worth.
    """

    def __init__(self, params: EstimatorParams | None = None, *, compensate_delay: bool = True) -> None:
        self.params = params or EstimatorParams()
        n = self.params.noise
        self.Q_slip_per_s = np.diag([n.slip_position_std_m_sqrt_s ** 2, n.slip_position_std_m_sqrt_s ** 2,
                                     n.slip_yaw_std_rad_sqrt_s ** 2])
        self.R_fix_default = np.diag([n.fix_position_std_m ** 2, n.fix_position_std_m ** 2,
                                      n.fix_yaw_std_rad ** 2])
        self.gate_d2 = chi2_ppf(self.params.gate_probability, 3)
        self.compensate_delay = compensate_delay
        self._history_ns = int(round(self.params.history_s / NS))
        self._max_gap_ns = int(round(self.params.max_odom_gap_s / NS))
        self._events: list[_Odom | _Fix] = []
        self._keys: list[tuple[int, int]] = []     # (stamp_ns, order), sorted, parallel to _events
        self._pending: list[_Fix] = []
        self._base = _Checkpoint(-(2 ** 62), None, None)   # state before the oldest event kept
        self._last_odom_ns: int | None = None
        self._consecutive_rejections = 0
        self.counts: dict[str, int] = {d: 0 for d in (FixDecision.INIT, FixDecision.ACCEPTED, FixDecision.REJECTED,
                                                      FixDecision.RESET, FixDecision.TOO_OLD,
                                                      FixDecision.DUPLICATE)}
        self.last_fix_d2 = float("nan")
        self.replayed_events = 0   # how many events re-runs have re-processed, for diagnostics

    # ---------------------------------------------------------------- queries
    @property
    def initialized(self) -> bool:
        return bool(self._events) and self._events[-1].x is not None

    @property
    def stamp_ns(self) -> int | None:
        """Stamp of the newest odometry sample (the time the estimate refers to)."""
        return self._last_odom_ns

    def estimate(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(pose, covariance) at ``stamp_ns``, or None before the first fix."""
        if not self.initialized:
            return None
        x, P = self._events[-1].x, self._events[-1].P
        assert x is not None and P is not None  # x and P are set together
        return x.copy(), P.copy()

    # ---------------------------------------------------------------- inputs
    def predict(self, stamp_ns: int, u: np.ndarray, Sigma_u: np.ndarray) -> None:
        """Odometry: the base twist ``u`` (with covariance) held over (previous stamp, stamp_ns].

        Stamps must increase (the caller validates its input; this raises ValueError).
        """
        stamp_ns = int(stamp_ns)
        if self._last_odom_ns is not None and stamp_ns <= self._last_odom_ns:
            raise ValueError(f"BasePoseEKF.predict: stamp {stamp_ns} not after {self._last_odom_ns}")
        gap = self._last_odom_ns is not None and stamp_ns - self._last_odom_ns > self._max_gap_ns
        self._last_odom_ns = stamp_ns
        first = self._insert(_Odom(stamp_ns, np.asarray(u, float).reshape(3).copy(),
                                   np.asarray(Sigma_u, float).reshape(3, 3).copy(), gap))
        due = [f for f in self._pending if f.stamp_ns <= stamp_ns]
        if due:
            self._pending = [f for f in self._pending if f.stamp_ns > stamp_ns]
            first = min([first] + [self._insert(f) for f in due])
        self._replay(first)
        self._prune()

    def add_fix(self, stamp_ns: int, z: np.ndarray, R: np.ndarray | None = None) -> tuple[str, float]:
        """A pose fix (x_m, y_m, yaw_rad) taken at ``stamp_ns``, with covariance R (default: params).

        Returns (decision, d2): the ``FixDecision`` and the squared Mahalanobis distance
        (nan unless it was gated now).
        """
        stamp_ns = int(stamp_ns)
        z = np.asarray(z, float).reshape(3).copy()
        z[2] = wrap_angle(z[2])
        R = self.R_fix_default.copy() if R is None else np.asarray(R, float).reshape(3, 3).copy()
        if not self.compensate_delay and self._last_odom_ns is not None:
            stamp_ns = max(stamp_ns, self._last_odom_ns)
        fix = _Fix(stamp_ns, z, R)
        if stamp_ns < self._base.stamp_ns:
            self.counts[FixDecision.TOO_OLD] += 1
            return FixDecision.TOO_OLD, float("nan")
        i = bisect.bisect_left(self._keys, (stamp_ns, _Fix.order))
        if (i < len(self._keys) and self._keys[i] == (stamp_ns, _Fix.order)) \
                or any(f.stamp_ns == stamp_ns for f in self._pending):
            self.counts[FixDecision.DUPLICATE] += 1
            return FixDecision.DUPLICATE, float("nan")
        if self._last_odom_ns is None or stamp_ns > self._last_odom_ns:
            self._pending.append(fix)
            return FixDecision.PENDING, float("nan")
        self._replay(self._insert(fix))
        assert fix.decision is not None  # _replay fused it
        return fix.decision, fix.d2

    # ---------------------------------------------------------------- the filter
    def _insert(self, ev: _Odom | _Fix) -> int:
        key = (ev.stamp_ns, ev.order)
        i = bisect.bisect_right(self._keys, key)
        self._keys.insert(i, key)
        self._events.insert(i, ev)
        return i

    def _replay(self, first: int) -> None:
        """Re-run the filter over events[first:] from the state before them."""
        prev = self._events[first - 1] if first > 0 else self._base
        x, P, t_ns = prev.x, prev.P, prev.stamp_ns
        self.replayed_events += max(0, len(self._events) - first - 1)
        for j in range(first, len(self._events)):
            ev = self._events[j]
            if isinstance(ev, _Odom):
                if ev.gap:
                    x = P = None                      # unknown motion: wait for the next fix
                elif x is not None:
                    assert P is not None  # x and P are set together
                    x, P = predict_pose(x, P, ev.u, ev.Sigma_u, (ev.stamp_ns - t_ns) * NS, self.Q_slip_per_s)
            else:
                if x is not None and ev.stamp_ns > t_ns:
                    assert P is not None  # x and P are set together
                    nxt = self._next_odom(j)          # its twist holds over the split interval
                    x, P = predict_pose(x, P, nxt.u, nxt.Sigma_u, (ev.stamp_ns - t_ns) * NS, self.Q_slip_per_s)
                x, P = self._fuse(ev, x, P)
            ev.x, ev.P = x, P
            t_ns = ev.stamp_ns

    def _next_odom(self, j: int) -> _Odom:
        for ev in self._events[j + 1:]:
            if isinstance(ev, _Odom):
                return ev
        raise AssertionError("a fix is fused only once odometry has passed it")

    def _fuse(self, fix: _Fix, x: np.ndarray | None,
              P: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
        if fix.decision == FixDecision.INIT and x is not None:
            # it initialised the filter, but an earlier fix has since arrived: gate it anew
            self.counts[FixDecision.INIT] -= 1
            fix.decision = None
        if fix.decision is None:
            fix.decision = self._decide(fix, x, P)
            self.counts[fix.decision] += 1
        if fix.decision in (FixDecision.INIT, FixDecision.RESET) or (fix.decision == FixDecision.ACCEPTED and x is None):
            return fix.z.copy(), fix.R.copy()
        if fix.decision == FixDecision.REJECTED or x is None:
            return x, P
        assert P is not None  # x and P are set together
        nu = fix.z - x
        nu[2] = wrap_angle(nu[2])
        S = P + fix.R
        K = np.linalg.solve(S, P).T                   # K = P S^-1 (P, S symmetric)
        I_K = np.eye(3) - K
        x_new = x + K @ nu
        x_new[2] = wrap_angle(x_new[2])
        P_new = I_K @ P @ I_K.T + K @ fix.R @ K.T     # Joseph form
        return x_new, 0.5 * (P_new + P_new.T)

    def _decide(self, fix: _Fix, x: np.ndarray | None, P: np.ndarray | None) -> str:
        if x is None:
            self._consecutive_rejections = 0
            return FixDecision.INIT
        assert P is not None  # x and P are set together
        nu = fix.z - x
        nu[2] = wrap_angle(nu[2])
        fix.d2 = float(nu @ np.linalg.solve(P + fix.R, nu))
        self.last_fix_d2 = fix.d2
        if fix.d2 <= self.gate_d2:
            self._consecutive_rejections = 0
            return FixDecision.ACCEPTED
        if self._consecutive_rejections >= self.params.reset_after_rejections:
            self._consecutive_rejections = 0
            return FixDecision.RESET
        self._consecutive_rejections += 1
        return FixDecision.REJECTED

    def _prune(self) -> None:
        """Forget events older than the history (keeping the state before the oldest kept)."""
        assert self._last_odom_ns is not None  # called after predict
        horizon_ns = self._last_odom_ns - self._history_ns
        n_old = bisect.bisect_left(self._keys, (horizon_ns, -1))
        n_old = min(n_old, len(self._events) - 1)
        if n_old <= 0:
            return
        last = self._events[n_old - 1]
        self._base = _Checkpoint(last.stamp_ns, last.x, last.P)
        del self._events[:n_old]
        del self._keys[:n_old]
