"""Trajectory tracking in the planner (issue 17): what the NMPC is given each period (pure, no zenoh).

:class:`Tracking` is the planner core's one hook for a moving reference. Without a trajectory
it hands the NMPC the goal (a set point: the same pose at every stage). With one
(:class:`mmpc.model.trajectory.Trajectory`, from the planner's ``trajectory`` parameter or the
``trajectory`` topic), at the control instant t_k:

- ``preview: true``: the preview, r(t_k + j tau) at stage j = 0..N (the OCP's per-stage
  references, eq. 13 with r_j in place of the set point), so the NMPC sees where the
  reference goes over its horizon;
- ``preview: false``: the moving point, r(t_k) at every stage (what a set-point NMPC does when
  it is handed a trajectory's current point each period): the comparison.

The errors the planner reports (``solver_stats``) are then against r(t_k); convergence and the
progress supervision (stuck / gave_up) wait for the end of the trajectory, after which its
last pose is the goal, held as a set point. Time: the trajectory's t = 0 is ``start_s`` after
the first control instant for a launch file's trajectory, and the stamp of its first pose for
one received on the topic (a first stamp of 0: at the next control instant).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmpc.errors import ConfigError
from mmpc.model.trajectory import Trajectory, TrajectoryLimits

__all__ = ["TrackingParams", "Tracking", "trajectory_from_params"]

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class TrackingParams:
    """How the planner tracks a trajectory (its ``tracking`` parameter)."""

    preview: bool = True          # stage j gets r(t_k + j tau); False: r(t_k) at every stage (no preview)
    start_s: float = 0.0          # a launch file's trajectory starts this long after the first control instant
    publish_step_s: float = 0.05  # ``trajectory/active``: the trajectory in force, sampled at this step

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise ConfigError(f"planner param 'tracking.start_s': expected >= 0 s, got {self.start_s!r}")
        if not (math.isfinite(self.publish_step_s) and self.publish_step_s > 0.0):
            raise ConfigError(f"planner param 'tracking.publish_step_s': expected > 0 s, got {self.publish_step_s!r}")


def trajectory_from_params(section: dict | None, variant: str, box_lower_m, box_upper_m,
                           source: str = "planner param 'trajectory'") -> Trajectory | None:
    """The planner's ``trajectory`` section parsed and checked (box, speeds within U), or None.

    A relative ``file:`` is looked up from the working directory, then in launch_configs/."""
    if section is None:
        return None
    from mmpc.model.robot import cached_robot
    from mmpc.paths import LAUNCH_DIR

    base = None
    if isinstance(section, dict) and "file" in section and not Path(str(section["file"])).is_absolute():
        base = Path.cwd() if (Path.cwd() / str(section["file"])).exists() else LAUNCH_DIR
    traj = Trajectory.from_mapping(section, source=source, base_dir=base)
    traj.check(box_lower_m, box_upper_m, TrajectoryLimits.from_robot(cached_robot(variant)),
               box_name="the OCP's end-effector box (backed off)")
    return traj


class Tracking:
    """The reference of each period: the goal as a set point, or a trajectory's preview."""

    def __init__(self, params: TrackingParams, tau_s: float, horizon: int) -> None:
        self.params = params
        self.tau_s, self.N = float(tau_s), int(horizon)
        self.trajectory: Trajectory | None = None
        self.t0_ns: int | None = None          # the trajectory's t = 0 on the stamps' clock (None: at the next instant)
        self._delay_ns = 0
        self._announce = False                 # trajectory/active to be published (once anchored)

    # ------------------------------------------------------------------ the trajectory in force
    def follow(self, trajectory: Trajectory, t0_ns: int | None = None, delay_s: float = 0.0) -> None:
        """Track ``trajectory`` from ``t0_ns`` (None: ``delay_s`` after the next control instant)."""
        self.trajectory, self.t0_ns = trajectory, t0_ns
        self._delay_ns = int(round(delay_s * NS_PER_S))
        self._announce = True

    def stop(self) -> None:
        """Back to the goal as a set point (a new goal replaces the trajectory)."""
        self.trajectory, self.t0_ns = None, None

    def t_s(self, stamp_ns: int) -> float:
        """The trajectory's time at a stamp (anchoring it at the first instant asked for)."""
        if self.t0_ns is None:
            self.t0_ns = int(stamp_ns) + self._delay_ns
        return (int(stamp_ns) - self.t0_ns) / NS_PER_S

    def moving(self, stamp_ns: int) -> bool:
        """A trajectory is in force and not over at this stamp (convergence and progress wait)."""
        return self.trajectory is not None and self.t_s(stamp_ns) < self.trajectory.duration_s

    # ------------------------------------------------------------------ the NMPC's reference
    def reference(self, stamp_ns: int, goal):
        """What ``Nmpc.solve`` gets at the instant ``stamp_ns``: the goal (p, R), or a ``Preview``: the
        preview or the moving point."""
        from mmpc.nmpc.controller import Preview  # here: the params (this module) load without casadi

        traj = self.trajectory
        if traj is None:
            return goal.p_world_ee, goal.R_world_ee
        t = self.t_s(stamp_ns)
        if self.params.preview:
            P, R = traj.preview(t, self.tau_s, self.N)                   # r(t_k + j tau), j = 0..N
        else:
            p, R0 = traj.pose(t)                                          # r(t_k) at every stage
            P, R = np.tile(p, (self.N + 1, 1)), np.tile(R0, (self.N + 1, 1, 1))
        return Preview(P, R)

    def pose(self, stamp_ns: int, goal) -> tuple[np.ndarray, np.ndarray]:
        """r(t_k): what the errors of this period are measured against (the goal without a trajectory)."""
        if self.trajectory is None:
            return goal.p_world_ee, goal.R_world_ee
        return self.trajectory.pose(self.t_s(stamp_ns))

    # ------------------------------------------------------------------ trajectory/active
    def take_announcement(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Once a trajectory is anchored: (stamps_ns, P, R) of it sampled at ``publish_step_s``, once."""
        if not self._announce or self.trajectory is None or self.t0_ns is None:
            return None
        self._announce = False
        traj = self.trajectory
        n = int(math.ceil(traj.duration_s / self.params.publish_step_s)) + 1
        t = np.linspace(0.0, traj.duration_s, n)
        P, R = traj.sample(t)
        return self.t0_ns + np.round(t * NS_PER_S).astype(np.int64), P, R
