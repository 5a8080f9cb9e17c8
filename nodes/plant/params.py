"""The plant's parameters: one typed dataclass, units in the names, defaults that run.

Robot facts (limits, masses, wheel geometry) are not here: they are read from the URDF
through ``mmpc.model.robot.RobotModel``. The control period and the end-effector box default
to the NMPC's (``mmpc.nmpc.config.NmpcConfig``); a launch file that changes them there passes
the same values here. Sensor noise comes from the estimator's shared
definition (``mmpc.estimator.params.SensorNoise``) so the filter and the simulated sensors
agree on one set of numbers.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

from mmpc.errors import ConfigError
from mmpc.estimator.params import SensorNoise
from mmpc.model.obstacles import Obstacle, parse_obstacles
from mmpc.model.variants import DEFAULT_VARIANT, check_variant
from mmpc.nmpc.config import NmpcConfig

__all__ = ["PlantParams", "TIMING_MODES"]

TIMING_MODES = ("realtime", "lockstep")


@dataclass(frozen=True)
class PlantParams:
    """Everything the simulated robot can be configured with (see nodes/plant/README.md)."""

    variant: str = DEFAULT_VARIANT       # robot variant (mmpc.model.variants); its planar URDF twin is simulated
    scenario: int = 1                    # Table 1 scenario whose stored initial configuration the robot starts in
    initial_base_pose: tuple[float, float, float] | None = None  # (x_m, y_m, yaw_rad): overrides the scenario's
    initial_q: tuple[float, ...] | None = None                   # rad, wam_j1..7: overrides the scenario's
    stop_after_s: float | None = None    # end the run after this much simulation time (None: run until stopped)
    physics_dt_s: float = 1.0 / 240.0    # physics step; tau_s must be a whole number of steps
    tau_s: float = NmpcConfig.tau_s      # control period of the planner (the NMPC's sampling time)
    mode: str = "realtime"               # "realtime" or "lockstep"; the node takes it from the launch timing
    watchdog_s: float | None = None      # silence before every motor is stopped; None -> 2 tau_s
    max_command_age_s: float | None = None  # a command answering a state (or stamped) older than this
                                         # is rejected; None -> watchdog_s (2 tau_s by default)
    traction_coeff: float = 0.4          # base force limit = traction_coeff * total mass * g (see README)
    joint_state_rate_hz: float = 80.0   # joint_states and ground truth, plus one at every control instant;
                                         # lockstep: joint_states only at the control instants (see README);
                                         # a whole number of physics steps apart (240 Hz / 3: every 12.5 ms)
    fix_rate_hz: float = 10.0            # absolute base-pose fix (localization) rate
    fix_latency_s: float = 0.0           # a fix sampled at t is published at t + latency, stamped t
    seed: int = 0                        # sensor-noise RNG seed; the node takes it from the launch seed
    noise: SensorNoise = field(default_factory=SensorNoise)
    ee_box_lower_m: tuple[float, float, float] | None = NmpcConfig.ee_box_lower_m  # end-effector box, world
    ee_box_upper_m: tuple[float, float, float] | None = NmpcConfig.ee_box_upper_m  # frame (the NMPC's); None: off
    manipulability_min: float | None = NmpcConfig.eps_manipulability  # det(J J^T) below this counts (15e),
                                         # checked at the joint-state rate; None: off
    joint_limit_tol_rad: float = 1e-3    # a joint counts as out of its limits beyond this
    speed_limit_tol: float = 0.02        # measured speed counts as over its limit beyond (1 + tol) * limit
    contact_tol_m: float = 0.001         # two bodies overlapping deeper than this count as a contact
    contact_check_every_steps: int = 1   # contacts checked every k-th physics step (a contact shorter than
                                         # k steps can be missed); 0: not checked (see README)
    obstacles: tuple[dict[str, Any], ...] = ()  # obstacle bodies in the world (mmpc.model.obstacles); the launch
                                         # file's top-level ``obstacles:`` section, the planner's same list
    lockstep_timeout_s: float = 5.0      # wall time to wait for the awaited command before stepping on
    lockstep_first_timeout_s: float = 120.0  # the same at instant 0 (the planner builds its solver)
    lockstep_wait_for: tuple[str, ...] = ("estimator", "planner")  # instances to wait for before instant 0
    realtime_factor: float = 1.0         # realtime mode: sim seconds per wall second
    gravity_m_s2: float = 9.81           # standard gravity
    gui: bool = False                    # PyBullet GUI instead of DIRECT

    def __post_init__(self) -> None:
        check_variant(self.variant)
        if self.mode not in TIMING_MODES:
            raise ConfigError(f"plant param 'mode': expected one of {TIMING_MODES}, got {self.mode!r}")
        for name in ("physics_dt_s", "tau_s", "joint_state_rate_hz", "fix_rate_hz", "traction_coeff",
                     "lockstep_timeout_s", "lockstep_first_timeout_s",
                     "realtime_factor"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"plant param {name!r}: expected > 0, got {getattr(self, name)!r}")
        if self.contact_tol_m < 0.0:
            raise ConfigError(f"plant param 'contact_tol_m': expected >= 0, got {self.contact_tol_m!r}")
        if self.contact_check_every_steps < 0:
            raise ConfigError("plant param 'contact_check_every_steps': expected >= 0 (0: off), "
                              f"got {self.contact_check_every_steps!r}")
        self.obstacle_set  # validated here: errors name the obstacle and its key
        if self.fix_latency_s < 0.0:
            raise ConfigError(f"plant param 'fix_latency_s': expected >= 0, got {self.fix_latency_s!r}")
        if (self.initial_base_pose is None) != (self.initial_q is None):
            raise ConfigError("plant params 'initial_base_pose'/'initial_q': give both or neither")
        if (self.ee_box_lower_m is None) != (self.ee_box_upper_m is None):
            raise ConfigError("plant params 'ee_box_lower_m'/'ee_box_upper_m': give both or neither")
        for name in ("joint_state_rate_hz", "fix_rate_hz"):  # evenly spaced samples, not 8.33 / 12.5 ms
            steps = 1.0 / (getattr(self, name) * self.physics_dt_s)
            if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
                raise ConfigError(f"plant param {name!r}: {getattr(self, name)!r} Hz is not a whole number of "
                                  f"physics steps (physics_dt_s={self.physics_dt_s}: {1.0 / self.physics_dt_s:g} Hz "
                                  f"/ {getattr(self, name)!r} Hz = {steps:.6g}); e.g. 120 or 80 Hz at 240 Hz")
        ratio = self.tau_s / self.physics_dt_s
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ConfigError(f"plant params: tau_s={self.tau_s} must be a whole number of physics_dt_s="
                              f"{self.physics_dt_s} steps (got {ratio:.6g})")

    @property
    def obstacle_set(self) -> tuple[Obstacle, ...]:
        """``obstacles`` parsed (``mmpc.model.obstacles.parse_obstacles``)."""
        return parse_obstacles(list(self.obstacles), source="plant param obstacles")

    # --- derived, in integer nanoseconds -------------------------------------------------
    @property
    def physics_dt_frac_s(self) -> Fraction:
        """The physics step as an exact fraction of a second (1/240 stays 1/240)."""
        return Fraction(self.physics_dt_s).limit_denominator(1_000_000)

    @property
    def steps_per_period(self) -> int:
        return round(self.tau_s / self.physics_dt_s)

    @property
    def tau_ns(self) -> int:
        return round(self.tau_s * 1e9)

    @property
    def watchdog_ns(self) -> int:
        return round((2.0 * self.tau_s if self.watchdog_s is None else self.watchdog_s) * 1e9)

    @property
    def max_command_age_ns(self) -> int:
        return self.watchdog_ns if self.max_command_age_s is None else round(self.max_command_age_s * 1e9)

    def replace(self, **changes) -> "PlantParams":
        return dataclasses.replace(self, **changes)
