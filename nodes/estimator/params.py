"""The estimator's parameters, and the sensor noise model it shares with the plant.

``SensorNoise`` is the ONE place for the sensor noise defaults: the plant draws its noisy
measurements with it and the estimator's filter weighs them with it, so the two agree unless
a config changes one side on purpose. ``EstimatorParams`` holds the rest (gating, history,
staleness, robot variant). Both are plain dataclasses with units in their names; the runtime builds
them from a config file (``mmpc.config.load``, which refuses unknown keys); the node
registry points at ``EstimatorParams`` as the estimator node's schema.
"""
from __future__ import annotations

import dataclasses
import math

from mmpc.errors import ConfigError
from mmpc.model.variants import DEFAULT_VARIANT, check_variant

__all__ = ["SensorNoise", "EstimatorParams"]


@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the plant's sensor noise (all white, independent, zero mean).

    - Pose fixes (``base_pose_fix``): x and y each with ``fix_position_std_m``, yaw with
      ``fix_yaw_std_rad``, in the world frame.
    - Wheel speeds (the wheel joints' ``velocity`` in ``joint_states``): each wheel's
      measured speed is ``omega (1 + wheel_speed_rel_std n) + wheel_speed_abs_std_rad_s n'``
      with n, n' ~ N(0, 1) drawn anew for every sample (so 1% of the speed by default).
    - Base slip: the true base motion departs from the twist its wheels imply by a random
      walk of ``slip_position_std_m_sqrt_s`` (m after 1 s, each axis) and
      ``slip_yaw_std_rad_sqrt_s`` (rad after 1 s): the variance grows linearly in time.
      A plant without slip should still leave it at its default (the filter then stays a
      little cautious, which costs nothing measurable: see the estimator's tests).
    - Arm joints: ``joint_position_std_rad`` and ``joint_velocity_std_rad_s`` on q, qdot
      (encoders: zero by default).
    """

    fix_position_std_m: float = 0.01
    fix_yaw_std_rad: float = math.radians(0.5)
    wheel_speed_rel_std: float = 0.01
    wheel_speed_abs_std_rad_s: float = 0.0
    slip_position_std_m_sqrt_s: float = 1e-3
    slip_yaw_std_rad_sqrt_s: float = 1e-3
    joint_position_std_rad: float = 0.0
    joint_velocity_std_rad_s: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"SensorNoise.{f.name}: expected a finite number >= 0, got {v!r}")
        if self.fix_position_std_m <= 0.0 or self.fix_yaw_std_rad <= 0.0:
            raise ConfigError("SensorNoise: fix_position_std_m and fix_yaw_std_rad must be > 0 "
                              "(a fix with zero variance would make the filter singular)")


@dataclasses.dataclass(frozen=True)
class EstimatorParams:
    """What the estimator needs besides the noise model.

    - ``gate_probability``: a fix is accepted when its squared Mahalanobis distance is below
      the chi-square quantile of this probability (3 degrees of freedom): 0.999 -> 16.27.
    - ``reset_after_rejections``: that many gated fixes in a row mean the filter, not the
      fixes, is wrong (e.g. the robot was moved by hand): the next one re-initialises it.
    - ``history_s``: how far back a late fix can still be fused (the filter re-runs from
      the fix's stamp); older fixes are dropped as ``too_old``. Must exceed the fix latency.
    - ``use_fix_covariance``: weigh a fix with the covariance in its message when that
      block (x, y, yaw) is a valid covariance, else with ``noise``.
    - ``joint_states_timeout_s``: no valid joint state received for longer than this (on the
      node's clock: wall time in realtime, ``clock`` in lockstep) -> stale. ``fix_timeout_s``: the newest fix's stamp older than this
      relative to the newest joint state -> stale. Both recover when the stream returns.
    - ``max_odom_gap_s``: two joint states further apart than this are not integrated
      across (the motion in the gap is unknown): the base pose is re-initialised by the
      next fix.
    - ``max_future_s``: a joint state or fix stamped more than this ahead of the node's clock
      is refused as ``future`` (by the runtime as ``stamp_future``, and by the core): one such
      sample, once accepted, would make every real one after it "not after the previous
      one". The clock is the wall clock in realtime (the plant stamps with its wall-anchored
      simulation time: a lead of ~0 on one host; the margin is for clock offsets between
      hosts), the ``clock`` topic in lockstep (the plant publishes an instant's clock before
      its measurements and the runtime pulls every waiting clock sample before checking:
      a lead of 0). The largest lead seen is on diagnostics (``joint_states_max_lead_s``).
    - ``reset_after_backwards``: that many joint states in a row stamped before the newest
      accepted one, yet in order among themselves and from one publisher, mean the time base
      jumped back (a restarted lockstep plant starts at 0, a rewound log): the filter restarts
      on the new time base (``time_base_resets``, event ``reset``) instead of refusing the
      stream for good. A single late or rogue sample is refused as before.
    - ``variant``: the robot model (``mmpc.model.variants``), the plant's.
    - ``publish_tf``: publish ``tf`` at every snapshot (``tf_static`` is published anyway).
    - ``stale_check_period_s``: how often the node re-checks staleness on its clock.
    """

    noise: SensorNoise = dataclasses.field(default_factory=SensorNoise)
    gate_probability: float = 0.999
    reset_after_rejections: int = 10
    history_s: float = 1.0
    use_fix_covariance: bool = True
    joint_states_timeout_s: float = 0.5
    fix_timeout_s: float = 1.0
    max_odom_gap_s: float = 0.5
    max_future_s: float = 0.5
    reset_after_backwards: int = 5
    variant: str = DEFAULT_VARIANT
    publish_tf: bool = True
    stale_check_period_s: float = 0.05

    def __post_init__(self) -> None:
        try:
            check_variant(self.variant)
        except Exception as exc:
            raise ConfigError(f"EstimatorParams.variant: {exc}") from None
        if not 0.5 < self.gate_probability < 1.0:
            raise ConfigError(f"EstimatorParams.gate_probability: expected in (0.5, 1), got {self.gate_probability}")
        if int(self.reset_after_rejections) < 1:
            raise ConfigError(f"EstimatorParams.reset_after_rejections: expected >= 1, got {self.reset_after_rejections}")
        if int(self.reset_after_backwards) < 2:
            raise ConfigError(f"EstimatorParams.reset_after_backwards: expected >= 2, got {self.reset_after_backwards}")
        for name in ("history_s", "joint_states_timeout_s", "fix_timeout_s", "max_odom_gap_s", "max_future_s",
                     "stale_check_period_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"EstimatorParams.{name}: expected a finite number of seconds > 0, got {v!r}")
