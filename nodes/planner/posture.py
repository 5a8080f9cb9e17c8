"""The posture recovery's choice (pure): a contact-free IK posture for the goal, once the planner is stuck.

When the progress supervision says ``stuck`` (:mod:`mmpc.planner.progress`), the NMPC's local
descent has come to rest on a constraint of the OCP short of a goal that the reachability study
reaches on another arm branch (README, "Random goals through the whole stack"): a 0.75 s horizon
cannot plan the reconfiguration. :class:`PostureFinder` solves the IK of the goal pose on the
collision model (:class:`mmpc.model.ik.ContactFreeIk`, the study's own NLP) with the OCP's
constraints: its joint limits (backed off by ``joint_limit_margin_rad``), its singularity bound
(``singularity_threshold``, eq. 15e), its covering spheres kept ``collision_self_margin_m`` off
the body and the floor (``collision_margin_m`` off obstacles when there are any) or, with
``collision_avoidance: false``, no contact rows, as the OCP. The starts: the measured
configuration, then ``posture_seeds`` starts of a fixed seeded set (the same every time: the
planner only knows the goal pose, and the same stream gives the same choice); in realtime no new
start after ``posture_budget_s`` of wall time (the robot is held at rest meanwhile; the event says
how many starts ran). In lockstep every start runs, so that the choice does not depend on the
machine's load (a wall-time budget cut goal 26's search to its first start on the loaded machine);
its time is bounded by the starts and ``posture_max_iter`` (1 to 3 s here, under load; beyond the
plant's 5 s lockstep wait the plant steps on with the robot at rest). Of the poses that
reach the goal (the NLP's own check: 1e-4 m, E^theta 1e-8, every row kept) it takes the one
closest to the measured q (Euclidean, rad: the smallest reconfiguration) among those whose
straight joint path from the measured configuration keeps the IK's rows (det(J J^T) and the body
rows, every ``PATH_STEP_RAD``): the drive follows about that path, and a posture behind the
singular set (the elbow stretched, q4 near 0.23 rad, say) cannot be driven to without crossing it
(measured on goal 26 of random_1.yaml: the closest posture, elbow the other way, was never reached).
With none such, the posture of the least violating path. Bounded: at most
``1 + posture_seeds`` IPOPT solves of at most ``posture_max_iter`` iterations (0.05 to 0.5 s
each here, the NLP built once, 0.4 s).

``start`` runs it at once (lockstep: the plant waits for the next command, simulated time
stands still) or in a worker thread (realtime; CasADi's IPOPT lets the control thread run,
measured: at most 14 ms without the GIL), the planner holding the robot at rest meanwhile.
"""
from __future__ import annotations

import concurrent.futures
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mmpc.model.ik import ContactFreeIk, IkSolution
from mmpc.model.obstacles import Obstacle
from mmpc.model.robot import cached_robot
from mmpc.nmpc.config import NmpcConfig
from mmpc.planner.progress import ProgressParams

__all__ = ["PostureChoice", "PostureFinder", "PATH_STEP_RAD", "PATH_TOL"]

#: the straight joint path to a posture is checked at points this far apart in every joint (the
#: singular set's dip along the elbow is about 0.06 rad wide at the OCP's threshold: measured) ...
PATH_STEP_RAD = 0.01
#: ... and kept when no row is below its bound by more than this (det / threshold - 1, or m)
PATH_TOL = 2e-3


@dataclass(frozen=True)
class PostureChoice:
    """What the IK found for one goal: the posture to drive to (None: no start reached the goal)."""

    q_rad: np.ndarray | None      # (7,) the chosen posture
    base_pose: np.ndarray | None  # (3,) x_m, y_m, yaw_rad of its IK solution (the base is free in the NLP)
    distance_rad: float           # |q_rad - q_measured|, rad
    hits: int                     # starts whose optimum reaches the goal
    tried: int                    # starts solved
    seed: int                     # the start it came from (0: the measured configuration)
    solve_time_s: float           # wall time of the whole search
    path_margin: float            # the worst IK row along the straight joint path to it (>= -PATH_TOL: kept)
    kept_paths: int               # postures found whose straight path keeps the rows

    def describe(self) -> str:
        """One line for the ``recovery_posture`` event."""
        head = (f"{self.hits} of {self.tried} IK starts reach the goal, {self.kept_paths} of them by a straight "
                f"joint path that keeps the OCP's rows ({self.solve_time_s:.2f} s)")
        if self.q_rad is None:
            return head
        q = ", ".join(f"{v:.3f}" for v in self.q_rad)
        where = "the measured configuration" if self.seed == 0 else f"seeded start {self.seed}"
        which = "the closest of those" if self.kept_paths else f"the least violating path (worst row {self.path_margin:.3g})"
        return f"{head}; {which}, from {where}, {self.distance_rad:.2f} rad away: q_ik=[{q}]"


class PostureFinder:
    """The contact-free IK with the OCP's constraints, built on first use; one search at a time."""

    def __init__(self, variant: str, nmpc: NmpcConfig, params: ProgressParams, obstacles: Sequence[Obstacle] = ()):
        self.variant, self.nmpc, self.params = variant, nmpc, params
        self._obstacles = tuple(obstacles)
        self._ik: ContactFreeIk | None = None
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None

    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        """The obstacles of the next search (the NLP is rebuilt if they changed)."""
        if tuple(obstacles) != self._obstacles:
            self._obstacles = tuple(obstacles)
            self._ik = None

    @property
    def ik(self) -> ContactFreeIk:
        if self._ik is None:
            cfg, robot = self.nmpc, cached_robot(self.variant)
            margin = max(cfg.collision_self_margin_m, cfg.collision_margin_m) if self._obstacles \
                else cfg.collision_self_margin_m
            self._ik = ContactFreeIk(self.variant, cfg.singularity_threshold, collision=cfg.collision_avoidance,
                                     obstacles=self._obstacles if cfg.collision_avoidance else (), margin_m=margin,
                                     q_lower=np.asarray(robot.q_lower) + cfg.joint_limit_margin_rad,
                                     q_upper=np.asarray(robot.q_upper) - cfg.joint_limit_margin_rad,
                                     max_iter=self.params.posture_max_iter)
        return self._ik

    def find(self, p_goal, R_goal, base_pose, q, budget_s: float | None = None) -> PostureChoice:
        """The search (module doc); never raises on a failed solve (it is a miss). ``budget_s``: no new
        start after this much wall time (None: every start, as in lockstep)."""
        ik = self.ik                       # built before the clock starts (PlannerCore builds it at start-up)
        t0 = time.perf_counter()
        q = np.asarray(q, float)
        rng = np.random.default_rng(self.params.posture_rng_seed)
        starts = [np.r_[np.asarray(base_pose, float), q]] + [ik.seed(p_goal, rng) for _ in range(self.params.posture_seeds)]
        w_now = starts[0]
        found: list[tuple[bool, float, float, IkSolution]] = []   # (path kept, path margin, distance, solution)
        tried = 0
        for i, w0 in enumerate(starts):
            if i > 0 and budget_s is not None and time.perf_counter() - t0 > budget_s:
                break                      # bounded in wall time: the measured configuration's start always runs
            tried += 1
            w, status = ik.solve_from(p_goal, R_goal, w0)
            if not np.all(np.isfinite(w)):
                continue
            sol = ik.judge(p_goal, R_goal, w, status, i)
            if sol.reaches:
                margin = self.path_margin(w_now, np.r_[sol.base_pose, sol.q])
                found.append((margin >= -PATH_TOL, margin, float(np.linalg.norm(sol.q - q)), sol))
        dt = time.perf_counter() - t0
        if not found:
            return PostureChoice(None, None, float("nan"), 0, tried, -1, dt, float("nan"), 0)
        kept = [f for f in found if f[0]]
        # the closest of those whose straight path keeps the rows; else the least violating path
        _, margin, d, sol = min(kept, key=lambda f: f[2]) if kept else max(found, key=lambda f: f[1])
        return PostureChoice(sol.q.copy(), sol.base_pose.copy(), d, len(found), tried, sol.seed, dt, margin, len(kept))

    def path_margin(self, w_from: np.ndarray, w_to: np.ndarray) -> float:
        """The worst row of the IK's constraints (det(J J^T) / threshold - 1, distances in m beyond
        their margins) along the straight path from ``w_from`` to ``w_to`` (base and q
        interpolated, at most PATH_STEP_RAD apart in every joint; the start excluded: the stuck
        robot rests on a bound)."""
        ik = self.ik
        points = max(2, int(np.ceil(np.max(np.abs(np.asarray(w_to)[3:] - np.asarray(w_from)[3:])) / PATH_STEP_RAD)))
        s = np.linspace(0.0, 1.0, points + 1)[1:, None]
        W = (1.0 - s) * np.asarray(w_from, float)[None, :] + s * np.asarray(w_to, float)[None, :]
        return float(np.min(ik.rows(W.T)))

    def start(self, p_goal, R_goal, base_pose, q, background: bool) -> concurrent.futures.Future:
        """The search now (``background`` False: the future is done on return) or in the worker thread."""
        args = (np.array(p_goal, float), np.array(R_goal, float), np.array(base_pose, float), np.array(q, float))
        if not background:
            fut: concurrent.futures.Future = concurrent.futures.Future()
            try:
                fut.set_result(self.find(*args, budget_s=None))
            except Exception as exc:  # noqa: BLE001 - the planner reports it and gives up on the recovery
                fut.set_exception(exc)
            return fut
        if self._pool is None:
            self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="posture_ik")
        return self._pool.submit(self.find, *args, budget_s=self.params.posture_budget_s)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
