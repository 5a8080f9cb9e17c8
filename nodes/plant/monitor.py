"""Constraint-violation counters kept at the plant (ground truth, every physics step).

Each monitored constraint keeps the number of physics steps it was violated, the time
outside (s) and the worst excess (in the constraint's unit). The report and the scenario
runner read them from diagnostics, so violations are counted where they happen, not where a
controller believes they happen.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Violation", "ConstraintMonitor"]


@dataclass
class Violation:
    """Tally of one constraint (all physics steps since the start)."""

    unit: str
    steps: int = 0
    worst: float = 0.0     # largest excess beyond the bound, in ``unit``
    episodes: int = 0      # separate entries into violation
    _inside: bool = True

    def update(self, excess: float, tol: float = 0.0) -> None:
        """``excess`` (beyond the bound) > ``tol`` counts as a violation this step."""
        if excess > tol:
            self.steps += 1
            self.worst = max(self.worst, float(excess))
            if self._inside:
                self.episodes += 1
            self._inside = False
        else:
            self._inside = True


@dataclass
class ConstraintMonitor:
    """Bounds to check, with tolerances; call ``update`` once per physics step."""

    q_lower_rad: np.ndarray
    q_upper_rad: np.ndarray
    qdot_max_rad_s: np.ndarray
    omega_max_rad_s: np.ndarray
    ee_lower_m: np.ndarray | None
    ee_upper_m: np.ndarray | None
    joint_limit_tol_rad: float
    speed_limit_tol: float
    tallies: dict[str, Violation] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.tallies = {
            "joint_position": Violation("rad"),
            "joint_speed": Violation("rad/s"),
            "wheel_speed": Violation("rad/s"),
        }
        if self.ee_lower_m is not None:
            self.tallies["ee_box"] = Violation("m")
        self._per_step = tuple(self.tallies)  # updated by ``update``; others have their own rate
        # one vector check for the common case (nothing violated): [q, |qdot|, |omega|, p_ee]
        n_q, n_w = len(self.q_lower_rad), np.size(self.omega_max_rad_s)
        inf3 = np.full(3, np.inf)
        omega_max = np.broadcast_to(self.omega_max_rad_s, (4,)) if n_w == 1 else self.omega_max_rad_s
        self._lo = np.concatenate([self.q_lower_rad - self.joint_limit_tol_rad, np.full(n_q + 4, -np.inf),
                                   -inf3 if self.ee_lower_m is None else self.ee_lower_m])
        self._hi = np.concatenate([self.q_upper_rad + self.joint_limit_tol_rad,
                                   (1.0 + self.speed_limit_tol) * np.asarray(self.qdot_max_rad_s, float),
                                   (1.0 + self.speed_limit_tol) * np.asarray(omega_max, float),
                                   inf3 if self.ee_upper_m is None else self.ee_upper_m])

    def update(self, q_rad: np.ndarray, qdot_rad_s: np.ndarray, omega_rad_s: np.ndarray,
               p_world_ee_m: np.ndarray | None) -> None:
        p = np.zeros(3) if p_world_ee_m is None else p_world_ee_m
        v = np.concatenate([q_rad, np.abs(qdot_rad_s), np.abs(omega_rad_s), p])
        if not ((v > self._hi).any() or (v < self._lo).any()):
            for name in self._per_step:
                self.tallies[name]._inside = True
            return
        excess_q = np.maximum(q_rad - self.q_upper_rad, self.q_lower_rad - q_rad)
        self.tallies["joint_position"].update(float(np.max(excess_q)), self.joint_limit_tol_rad)
        self.tallies["joint_speed"].update(self._speed_excess(qdot_rad_s, self.qdot_max_rad_s))
        self.tallies["wheel_speed"].update(self._speed_excess(omega_rad_s, self.omega_max_rad_s))
        if self.ee_lower_m is not None and p_world_ee_m is not None:
            excess_ee = np.maximum(p_world_ee_m - self.ee_upper_m, self.ee_lower_m - p_world_ee_m)
            self.tallies["ee_box"].update(float(np.max(excess_ee)))

    def update_manipulability(self, det_jjt: float, eps: float) -> None:
        """The singularity constraint (14e) as the paper means it: det(J J^T) >= eps (sampled)."""
        tally = self.tallies.setdefault("manipulability", Violation("det"))
        tally.update(eps - det_jjt)

    def _speed_excess(self, speed: np.ndarray, limit: np.ndarray) -> float:
        """Largest |speed| - limit if some speed exceeds (1 + tol) limit, else 0 (within tolerance)."""
        excess = np.abs(speed) - limit
        return float(np.max(excess)) if np.any(excess > self.speed_limit_tol * limit) else 0.0

    def summary(self, dt_s: float, sample_dt_s: dict[str, float] | None = None) -> dict[str, float]:
        """Flat key/value pairs for diagnostics: ``<name>.steps``, ``.time_s``, ``.episodes``, ``.worst``.

        ``sample_dt_s``: the sampling period of tallies not updated every physics step.
        """
        out: dict[str, float] = {}
        for name, v in self.tallies.items():
            out[f"violation.{name}.steps"] = v.steps
            out[f"violation.{name}.time_s"] = v.steps * (sample_dt_s or {}).get(name, dt_s)
            out[f"violation.{name}.episodes"] = v.episodes
            out[f"violation.{name}.worst_{v.unit.replace('/', '_per_')}"] = v.worst
        return out
