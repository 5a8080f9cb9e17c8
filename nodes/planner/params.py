"""The planner's parameters: one typed dataclass, units in the names, defaults that run.

The OCP's settings (tau, horizon, weights, end-effector box, singularity threshold, backend,
time budget) are the NMPC core's own :class:`~mmpc.nmpc.config.NmpcConfig`, nested here as
``nmpc`` (not copied). What the planner adds: which robot, the first goal, how it checks
incoming references and states, and when it calls the task done.

    mmpc node planner --set scenario=3 --set convergence.hold_s=2 --set nmpc.backend=ipopt
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from mmpc.errors import ConfigError
from mmpc.model.frames import INERTIAL_FRAMES
from mmpc.model.metrics import ORIENTATION_THRESHOLD, POSITION_THRESHOLD_M
from mmpc.model.obstacles import Obstacle, parse_obstacles
from mmpc.model.variants import DEFAULT_VARIANT, check_variant
from mmpc.nmpc.config import NmpcConfig
from mmpc.planner.progress import ProgressParams
from mmpc.planner.tracking import TrackingParams, trajectory_from_params

__all__ = ["PlannerParams", "GoalPose", "ConvergenceParams", "ReferenceChecks", "ProgressParams"]


@dataclass(frozen=True)
class GoalPose:
    """An explicit goal pose of ``ee_link`` in ``odom`` (instead of a scenario's reference)."""

    p_world_m: tuple[float, float, float]
    zyx_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)  # Table 1's angles: R = Rz(a) Ry(b) Rx(c)


@dataclass(frozen=True)
class ConvergenceParams:
    """The goal counts as reached when both errors stay below their thresholds for ``hold_s``."""

    position_threshold_m: float = POSITION_THRESHOLD_M   # |p_world_ee - p_ref|, m (Section 4: 1 mm)
    orientation_threshold: float = ORIENTATION_THRESHOLD  # E^theta = 3 - tr(R R_r^T), eq. (16) (1e-5)
    hold_s: float = 1.0                  # of state-stamp time (simulation time in lockstep)

    def __post_init__(self) -> None:
        for name in ("position_threshold_m", "orientation_threshold"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"planner param 'convergence.{name}': expected > 0, got {getattr(self, name)!r}")
        if not self.hold_s >= 0.0:
            raise ConfigError(f"planner param 'convergence.hold_s': expected >= 0, got {self.hold_s!r}")


@dataclass(frozen=True)
class ReferenceChecks:
    """How far a received reference may be from a valid pose before it is rejected."""

    rotation_tolerance: float = 1e-3         # ||R^T R - I||_F above this (or det R <= 0): not a rotation
    quaternion_norm_tolerance: float = 1e-2  # | ||q|| - 1 | above this: rejected (else normalised)
    frames: tuple[str, ...] = INERTIAL_FRAMES  # accepted header.frame_id (no tf lookup here)

    def __post_init__(self) -> None:
        for name in ("rotation_tolerance", "quaternion_norm_tolerance"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"planner param 'reference_checks.{name}': expected > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class PlannerParams:
    """Everything the planner node can be configured with.

    The first goal: ``goal`` if given, else the reference of the launch file's scenario,
    else the reference of Table 1's scenario ``scenario``. Any valid pose received later on
    the ``reference`` topic replaces it.
    """

    variant: str = DEFAULT_VARIANT         # robot model (mmpc.model.variants), the plant's
    nmpc: NmpcConfig = field(default_factory=NmpcConfig)  # the OCP and its solver (tau_s, horizon, budget, ...)
    scenario: int = 1                      # Table 1 scenario whose reference is the first goal
    goal: GoalPose | None = None           # an explicit first goal (overrides the scenarios)
    max_state_age_s: float | None = None   # older state snapshots are not acted on; None -> 2 tau_s
    convergence: ConvergenceParams = field(default_factory=ConvergenceParams)
    progress: ProgressParams = field(default_factory=ProgressParams)  # stuck / recovery / gave_up (progress.py)
    reference_checks: ReferenceChecks = field(default_factory=ReferenceChecks)
    latency_compensation: bool = True      # realtime: solve from the state predicted for when the command
                                           # takes over (the last command held over the measured latency); see README
    latency_extra_s: float = 0.002         # latency the planner cannot see, added to its measured
                                           # state-to-release time: the command's way to the plant and the
                                           # wait for the plant's next physics step (half of 1/240 s)
    obstacles: tuple[dict[str, Any], ...] = ()  # the first obstacle set (mmpc.model.obstacles; a launch file's
                                           # top-level `obstacles:`, handed here by the launcher); `obstacles` replaces it
    trajectory: dict[str, Any] | None = None  # a trajectory to track (mmpc.model.trajectory: waypoints or file);
                                           # the topic `trajectory` replaces it; checked here (box, U)
    tracking: TrackingParams = field(default_factory=TrackingParams)  # preview or not, start (planner/tracking.py)

    def __post_init__(self) -> None:
        check_variant(self.variant)
        parse_obstacles(self.obstacles, source="planner param 'obstacles'")
        if not (math.isfinite(self.latency_extra_s) and 0.0 <= self.latency_extra_s < self.nmpc.tau_s):
            raise ConfigError(f"planner param 'latency_extra_s': expected >= 0 s and < tau_s, got {self.latency_extra_s!r}")
        if self.max_state_age_s is not None and not (math.isfinite(self.max_state_age_s) and self.max_state_age_s > 0):
            raise ConfigError(f"planner param 'max_state_age_s': expected > 0 s or null, got {self.max_state_age_s!r}")
        self.trajectory_plan  # noqa: B018 - refuses a trajectory that leaves the box or U, at load time
        if self.goal is not None:
            lo, hi = self.nmpc.ee_box_lower_m, self.nmpc.ee_box_upper_m
            for i, v in enumerate(self.goal.p_world_m):
                if not (math.isfinite(v) and lo[i] <= v <= hi[i]):
                    raise ConfigError(f"planner param 'goal.p_world_m[{i}]': {v!r} m is outside the end-effector box "
                                      f"[{lo[i]:g}, {hi[i]:g}] (nmpc.ee_box_lower_m / ee_box_upper_m)")

    @property
    def trajectory_plan(self):
        """``trajectory``, parsed and checked (a :class:`~mmpc.model.trajectory.Trajectory`), or None."""
        return trajectory_from_params(self.trajectory, self.variant, *self.nmpc.ee_box_backed_off_m)

    @property
    def obstacle_set(self) -> tuple[Obstacle, ...]:
        """``obstacles``, parsed."""
        return parse_obstacles(self.obstacles, source="planner param 'obstacles'")

    @property
    def tau_s(self) -> float:
        """The control period: the NMPC's sampling time (one source)."""
        return float(self.nmpc.tau_s)

    @property
    def state_age_limit_s(self) -> float:
        """``max_state_age_s``, defaulting to two control periods."""
        return 2.0 * self.tau_s if self.max_state_age_s is None else float(self.max_state_age_s)
