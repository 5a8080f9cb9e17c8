"""Seeded random goals reachable from the Table 1 starts, and the start-freeze check (issue 18).

A goal is reachable by construction: it is the end-effector pose of a random configuration
(base pose within ``base_radius_m`` of the start's, any yaw, q inside the joint limits by
``q_inset_rad``) that is itself admissible: the tool inside the OCP's backed-off box,
det(J J^T) >= ``det_factor`` * eps, and, when ``collision`` is given, no contact of the exact
shapes (PyBullet) and every covering sphere clear of the body by the OCP's margin.

    goals = random_goals(robot, scenarios, 40, seed=1)
    frozen = start_freezes(nmpc, goal, periods=25)     # did the robot never move off its start?
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmpc.model.robot import RobotModel
from mmpc.model.scenarios import Scenario
from mmpc.nmpc.closed_loop import KinematicPlant
from mmpc.nmpc.config import NmpcConfig
from mmpc.nmpc.controller import Nmpc

__all__ = ["Goal", "random_goals", "start_freezes"]


@dataclass(frozen=True)
class Goal:
    index: int
    scenario: Scenario           # whose start
    p_ref: np.ndarray
    R_ref: np.ndarray
    base_pose: np.ndarray        # a configuration that reaches it
    q: np.ndarray


def random_goals(robot: RobotModel, scenarios: dict[int, Scenario], n: int, seed: int = 1,
                 base_radius_m: float = 1.0, q_inset_rad: float = 0.1, det_factor: float = 3.0,
                 collision=None, checker=None) -> list[Goal]:
    """``n`` seeded goals (module doc); ``collision``: a CollisionRows to keep the spheres clear,
    ``checker``: a ContactChecker for the exact shapes."""
    cfg = NmpcConfig()
    lo, hi = cfg.ee_box_backed_off_m
    rng = np.random.default_rng(seed)
    q_lo, q_hi = np.asarray(robot.q_lower) + q_inset_rad, np.asarray(robot.q_upper) - q_inset_rad
    ids = sorted(scenarios)
    goals: list[Goal] = []
    while len(goals) < n:
        s = scenarios[ids[len(goals) % len(ids)]]
        q = rng.uniform(q_lo, q_hi)
        base = np.r_[np.asarray(s.initial_base_pose[:2], float) + rng.uniform(-base_radius_m, base_radius_m, 2),
                     rng.uniform(-np.pi, np.pi)]
        p, R = robot.fk_world_ee(base, q)
        if np.any(p < lo + 0.02) or np.any(p > hi - 0.02):
            continue
        if robot.manipulability(q) < det_factor * cfg.eps_manipulability:
            continue
        if collision is not None and np.min(collision.self_clearances([q])) < 0.0:
            continue
        if checker is not None:
            checker.set_configuration(q, base)
            if checker.contacts(0.0):
                continue
        goals.append(Goal(len(goals), s, p, R, base, q))
    return goals


def start_freezes(nmpc: Nmpc, goal: Goal, periods: int = 25) -> tuple[bool, str]:
    """Run ``periods`` periods from the goal's Table 1 start (kinematic plant): (frozen, reason),
    frozen when the arm and base never moved (every solve failed, or every command zero)."""
    s = goal.scenario
    plant = KinematicPlant(nmpc.robot, s.initial_base_pose, s.initial_q)
    nmpc.reset()
    texts: dict[str, int] = {}
    moved = 0.0
    for _ in range(periods):
        r = nmpc.solve(plant.measure(), (goal.p_ref, goal.R_ref))
        if r.status != 0:
            texts[r.status_text] = texts.get(r.status_text, 0) + 1
        plant.step(r.u, r.qdot, nmpc.config.tau_s)
        moved = max(moved, float(np.max(np.abs(plant.q - np.asarray(s.initial_q)))),
                    float(np.max(np.abs(plant.base_pose[:2] - np.asarray(s.initial_base_pose[:2])))))
    reason = max(texts, key=texts.__getitem__) if texts else ""
    return moved < 1e-3, f"{sum(texts.values())} of {periods} solves failed{': ' + reason if reason else ''}"
