"""Constraint-violation counters kept at the plant (ground truth, every physics step).

Each monitored constraint keeps the number of physics steps it was violated, the time
outside (s) and the worst excess (in the constraint's unit). The report and the scenario
runner read them from diagnostics, so violations are counted where they happen, not where a
controller believes they happen.

Speeds are checked twice, because "U at the motors" and "the measured speed" are different
facts on a robot with torque-limited drives:

- ``motor_command`` (a violation): a motor's velocity target outside U (|qdot| > qdot_max,
  |H u|_inf > omega_max). The drive limits make this impossible; the tally proves it.
- ``joint_speed`` / ``wheel_speed`` (violations): a measured speed beyond (1 + tol) limit
  while that joint's drive was NOT at its torque limit, i.e. not explained by the drive.
- ``tracking.joint_speed`` / ``tracking.wheel_speed`` (not violations; reported by
  ``tracking_summary``): a measured speed beyond (1 + tol) limit while that joint's drive
  delivered its full torque (URDF effort) against it. The target was inside U but the
  motor could not hold it: gravity and the reaction of the other joints accelerating
  (the mass matrix couples them) back-drove it. A real torque-limited drive does the same.

Contacts (``contact``, m; ``update_contacts``, at the plant's contact-check rate): every pair of
bodies overlapping deeper than the tolerance (``mmpc.plant.contacts``) has its own tally in
``contact_pairs`` (``"base_link/wam_link3"``: checks in contact, worst depth, episodes); the
``contact`` tally sums them: its episodes are the pairs' episodes added up (two pairs entering
contact together are two), its steps the checks with any contact, its worst the deepest.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterable

import numpy as np

if TYPE_CHECKING:
    from mmpc.plant.contacts import Contact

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
    omega_max_rad_s: float | np.ndarray  # one bound for the four wheels, or one each
    ee_lower_m: np.ndarray | None
    ee_upper_m: np.ndarray | None
    joint_limit_tol_rad: float
    speed_limit_tol: float
    contacts_checked: bool = False   # a ``contact`` tally from the start (else from the first check)
    tallies: dict[str, Violation] = field(default_factory=dict)
    tracking: dict[str, Violation] = field(default_factory=dict)  # speed over its limit, drive saturated
    contact_pairs: dict[str, Violation] = field(default_factory=dict)  # "a/b" -> its contacts (m), once seen

    def __post_init__(self) -> None:
        self.tallies = {
            "joint_position": Violation("rad"),
            "joint_speed": Violation("rad/s"),
            "wheel_speed": Violation("rad/s"),
            "motor_command": Violation("rad/s"),
        }
        self.tracking = {"joint_speed": Violation("rad/s"), "wheel_speed": Violation("rad/s")}
        if self.ee_lower_m is not None:
            self.tallies["ee_box"] = Violation("m")
        if self.contacts_checked:
            self.tallies["contact"] = Violation("m")
        # updated by ``update``; the others by their own calls, at their own rate
        self._per_step = tuple(n for n in ("joint_position", "joint_speed", "wheel_speed", "ee_box") if n in self.tallies)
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

    def update_motor_targets(self, qdot_target_rad_s: np.ndarray, omega_target_rad_s: np.ndarray) -> None:
        """U at the motors: the velocity targets the drives were given this step (no tolerance
        but round-off: 1e-9 of the limit)."""
        excess = max(float(np.max(np.abs(qdot_target_rad_s) - self.qdot_max_rad_s)),
                     float(np.max(np.abs(omega_target_rad_s) - self.omega_max_rad_s)))
        self.tallies["motor_command"].update(excess, 1e-9 * float(np.max(self.qdot_max_rad_s)))

    def update(self, q_rad: np.ndarray, qdot_rad_s: np.ndarray, omega_rad_s: np.ndarray,
               p_world_ee_m: np.ndarray | None, arm_saturated: np.ndarray | None = None,
               wheel_saturated: np.ndarray | None = None) -> None:
        """One physics step's true state; ``*_saturated``: which drives were at their torque
        limit this step (None: none), which moves a speed excess from violation to tracking."""
        p = np.zeros(3) if p_world_ee_m is None else p_world_ee_m
        v = np.concatenate([q_rad, np.abs(qdot_rad_s), np.abs(omega_rad_s), p])
        if not ((v > self._hi).any() or (v < self._lo).any()):
            for name in self._per_step:
                self.tallies[name]._inside = True
            for t in self.tracking.values():
                t._inside = True
            return
        excess_q = np.maximum(q_rad - self.q_upper_rad, self.q_lower_rad - q_rad)
        self.tallies["joint_position"].update(float(np.max(excess_q)), self.joint_limit_tol_rad)
        for name, speed, limit, sat in (("joint_speed", qdot_rad_s, self.qdot_max_rad_s, arm_saturated),
                                        ("wheel_speed", omega_rad_s, self.omega_max_rad_s, wheel_saturated)):
            sat = np.zeros(np.size(speed), bool) if sat is None else np.asarray(sat, bool)
            self.tallies[name].update(self._speed_excess(speed, limit, ~sat))
            self.tracking[name].update(self._speed_excess(speed, limit, sat))
        if self.ee_lower_m is not None and p_world_ee_m is not None:
            excess_ee = np.maximum(p_world_ee_m - self.ee_upper_m, self.ee_lower_m - p_world_ee_m)
            self.tallies["ee_box"].update(float(np.max(excess_ee)))

    def update_contacts(self, contacts: Iterable[Contact]) -> None:
        """One contact check: ``contacts`` are the pairs overlapping deeper than the tolerance now."""
        total = self.tallies.setdefault("contact", Violation("m"))
        depth_m = {c.pair: c.depth_m for c in contacts}
        for pair, tally in self.contact_pairs.items():
            if pair not in depth_m:
                tally._inside = True
        for pair, d in depth_m.items():
            tally = self.contact_pairs.setdefault(pair, Violation("m"))
            total.episodes += int(tally._inside)   # a pair entering contact: one episode
            tally.update(d)
        if depth_m:
            total.steps += 1
            total.worst = max(total.worst, *depth_m.values())

    def contact_summary(self) -> dict[str, float]:
        """``"a/b"`` -> worst depth (mm) of every pair that has been in contact, deepest first."""
        pairs = sorted(self.contact_pairs.items(), key=lambda kv: -kv[1].worst)
        return {pair: round(1e3 * v.worst, 3) for pair, v in pairs}

    def update_manipulability(self, det_jjt: float, eps: float) -> None:
        """The singularity constraint (15e) as the paper means it: det(J J^T) >= eps (sampled)."""
        tally = self.tallies.setdefault("manipulability", Violation("det"))
        tally.update(eps - det_jjt)

    def _speed_excess(self, speed: np.ndarray, limit: float | np.ndarray, which: np.ndarray) -> float:
        """Largest |speed| - limit among ``which`` if one of them exceeds (1 + tol) limit, else 0."""
        excess = np.where(which, np.abs(speed) - limit, -np.inf)
        return float(np.max(excess)) if np.any(excess > self.speed_limit_tol * np.broadcast_to(limit, excess.shape)) else 0.0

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

    def tracking_summary(self, dt_s: float) -> dict[str, float]:
        """The drive-saturation events, as ``tracking.<name>.steps``, ``.time_s``, ``.episodes``, ``.worst``."""
        out: dict[str, float] = {}
        for name, v in self.tracking.items():
            out[f"tracking.{name}.steps"] = v.steps
            out[f"tracking.{name}.time_s"] = v.steps * dt_s
            out[f"tracking.{name}.episodes"] = v.episodes
            out[f"tracking.{name}.worst_{v.unit.replace('/', '_per_')}"] = v.worst
        return out
