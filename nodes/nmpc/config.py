"""The NMPC's settings: one typed dataclass, units in the names, defaults = the paper (Section 4).

    cfg = NmpcConfig()                                   # tau 0.15 s, N = 5, the paper's weights
    cfg = NmpcConfig(backend="ipopt", horizon=10)        # the paper's solver, a longer horizon
    cfg = mmpc.config.from_dict(NmpcConfig, {...}, source="planner.yaml")   # from a file

Weights are a scalar (times the identity, as in the paper) or the full diagonal. Everything the
OCP needs from the robot (joint limits, speed limits, the wheel map H) comes from the URDF
through :class:`mmpc.model.robot.RobotModel`, not from here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Literal

import numpy as np

from mmpc.errors import ConfigError

__all__ = ["NmpcConfig", "Backend", "BACKENDS"]

Backend = Literal["rti", "ipopt"]
BACKENDS: tuple[str, ...] = ("rti", "ipopt")

Weight = float | tuple[float, ...]



@dataclass(frozen=True)
class NmpcConfig:
    """The OCP of eq. (15) and how it is solved. Defaults reproduce Section 4 of the paper.

    Problem (eqs. 13-15):
      tau_s, horizon                 sampling time and N
      Q_p, Q_theta, S_p, S_theta, R  stage / terminal weights of eq. (13); scalar or diagonal
      S_p_collision                  the terminal position weight used instead of S_p while the
                                     collision rows are on (None: S_p); 50: where the upper arm
                                     rides the chassis row (paper scenarios 3-6) S_p = 2 leaves a
                                     slow mode (a 45 s time constant, README); with the rows off S_p
                                     applies, so the paper's OCP stays whole
      joint_limit_margin_rad         the joint limits (15c) the OCP imposes on its predicted stages
                                     are the URDF's backed off by this: a plan that rides a limit
                                     puts the joint on the plant's mechanical stop, where a slow
                                     drive cannot pull it off and the chain around it does not
                                     follow its commands (PyBullet: paper scenario 7 parked 0.9 mm
                                     short, README); real controllers keep software limits inside
                                     the stops alike. 0: the paper's limits
      ee_box_lower_m/upper_m         the end-effector box of X (world frame)
      ee_box_margin_m                the box is backed off by this on predicted stages: the
                                     worst one-step error of the Euler model at the speed
                                     limits (measured, see tests/test_nmpc_ocp.py), so a
                                     predicted position inside the tightened box lands inside
                                     the real box at the plant
      ee_box_floor_margin_m          the box's floor (lower z face) is backed off by this more:
                                     braking a downward motion, a torque-limited drive works
                                     against gravity and lags its command (the shoulder, arm
                                     stretched out: 13 mm below the exact kinematics, measured);
                                     the upper face cannot take more (the scenarios start 10 mm
                                     under it and can only descend 3.8 mm in one period)
      eps_manipulability             threshold of the singularity constraint det(J J^T) >= eps
                                     (eq. 15e, with the 6x7 geometric Jacobian); see README.
                                     The plant's monitor counts a violation below this.
      singularity_margin_factor      the OCP imposes det(J J^T) >= factor * eps on its predicted
                                     stages (the box's margin, for (15e)): the constraint is
                                     sampled and the realtime plant lags the model (command
                                     latency, drives), so a plan riding exactly on eps puts the
                                     plant below it; 1 = the paper's constraint. Below every
                                     start (4.7e-6): see README
      singularity_substeps           (15e) is also imposed between the stages, at q_k + (j/M) tau
                                     qdot_k, j = 1..M-1 (the joints move on straight lines):
                                     near a singular set det(J J^T) can dip for 40 ms between
                                     two samples that both meet it; 1 = at the stages only
      singularity_form               "det": det(J J^T) >= eps (the paper's form), "log_det":
                                     log det(J J^T) >= log eps (same set; its linearisation holds
                                     over far larger steps: det changes by a factor e per 4-5 mrad
                                     near the starts, its logarithm by 1; the default, issue 18)
      singularity_check_factor       the controller refuses a command that takes det(J J^T) below
                                     this times eps at the next instant or between (unless it raises
                                     det): the plant's guarantee with room for its lag. Between it
                                     and the OCP's (soft) threshold the penalty has weighed the step
                                     already; refusing there froze the robot (issue 18)
      singularity_check_step_rad     ... and it samples det(J J^T) along the commanded joint path
                                     (a straight line) at most this far apart (max-norm, rad): at
                                     full speed a path can cross the singular set between the OCP's
                                     substeps (37.5 ms, 19 mrad apart) and come out above the
                                     threshold (paper scenario 8 with S_p 50: det 4e-12 at the
                                     plant between samples of 1.7e-6; README). 2 mrad keeps a dip
                                     between two samples within a factor 1.25 (log det moves about
                                     1 per 4-5 mrad there), under the factor 1.5 to eps
      singularity_check_brake_s      ... and a command must leave the arm, were it stopped at the
                                     next instant (the zero command, the last fallback), at det(J J^T)
                                     >= eps through its drives' braking: at q + (tau + t) qdot,
                                     0 < t <= this (or no lower than now). The torque-limited drives
                                     run on by up to 10 ms of their speed when stopped (PyBullet,
                                     measured); near the elbow's singular set 1.2 mrad of it took
                                     det from 2 eps to 0.96 eps (paper goal 23 of random_1.yaml,
                                     README). 0: not checked
      soft_constraints               the state rows (box, (15e), collisions) with slacks and an
                                     exact L1 penalty, so every QP is feasible (issue 18); U and
                                     the joint limits stay hard. False: all hard, the box as bounds
                                     (the OCP before issue 18)
      penalty_box, penalty_singularity, penalty_collision
                                     rho of each kind's slacks (per unit of the scaled row: cm for
                                     the box and distances, nepers of log det or eps of det); above
                                     the rows' multipliers (measured: README), so the penalty is exact
      slack_hessian                  mu of the slacks' mu s^2 / 2 (HPIPM's Riccati needs a positive
                                     definite control Hessian; changes nothing at s = 0)
      collision_avoidance            minimum-distance rows of the arm's covering spheres against the
                                     chassis, the floor, the arm's own bodies and the obstacles
                                     (issue 13; mmpc.nmpc.collision_rows). False: the paper's OCP
      collision_margin_m             clearance the rows keep beyond the spheres (which already
                                     contain the shapes by 15 mm): the worst one-step error of the
                                     sphere centres at the limits of U (measured, README)
      collision_self_margin_m        the same for the rows of the robot's own body and the floor:
                                     functions of q alone, which integrates exactly, so only the
                                     dip between their samples counts (measured, README)
      posture_term                   the OCP carries a posture term w_q |q_k - q_ref|^2 over its
                                     stages 1..N, q_ref and w_q parameters of each solve
                                     (``Nmpc.set_posture``; the planner's posture recovery, issue 18):
                                     w_q = 0 unless set, and then the OCP's numbers are the paper's
                                     bit for bit (tests/test_nmpc_posture.py). False: not built at all
      collision_substeps             the self rows (q only) at this many points of each period
                                     (the last one the period's end); obstacles at the end points
      collision_rows_self, collision_rows_world, collision_rows_footprint
                                     how many of the candidate rows the OCP carries (per point;
                                     the broad phase picks the nearest each solve: collision_rows)
    Solution:
      backend                        "rti" (Gauss-Newton SQP real-time iteration on hpipm,
                                     compiled stage functions) or "ipopt" (the paper's: exact
                                     Hessian, MUMPS)
      rti_iterations                 at most this many SQP iterations per solve for "rti" (1 = the
                                     pure real-time iteration)
      rti_step_tol                   ... stopping early when a step's inf-norm is below this: one
                                     iteration a period at steady progress, more in transients
      rti_iteration_budget_s         ... and starting no further iteration that would end after this
                                     much wall time (None: no limit; a solve stays usable, unlike
                                     one that overruns time_budget_s)
      rti_keep_iterate               a QP that fails after the first one ends the SQP with the
                                     iterate of the QPs that solved (as the iteration budget does)
                                     instead of failing the solve (issue 18: HPIPM's iteration limit
                                     at the 9th SQP iteration froze two random goals at their start)
      rti_line_search, rti_line_search_steps
                                     backtrack each SQP step on the exact-penalty merit function
                                     (halving, at most this many trials): full Gauss-Newton steps
                                     cycle at long horizons (issue 14; README)
      rti_step_stages                ... the stopping test looks at the step of the first this many
                                     stages (None: the whole step). 1 (issue 14): the command's step;
                                     the tail's steps (the end state's joints, weakly determined, and
                                     2-cycles at long horizons) converge over the next periods.
                                     Measured on the eight N = 5 loops: the same settling times and
                                     rest points, 3.36 -> 2.76 iterations a solve (README)
      rti_regularisation             lm of a Levenberg-Marquardt term lm |dw|^2 / 2 in each SQP step's QP
                                     (a proximal step: the fixed points, the KKT points, are the same;
                                     0: the Gauss-Newton step itself; issue 14, README)
      rti_cycle_damping              a step that reverses the last one (cosine < -0.5: the 2-cycles of
                                     full Gauss-Newton steps at long horizons) is halved
      shift_simulate_tail            the warm start's new last state is the model's successor of the
                                     shifted last state under the repeated last control (its defect
                                     zero), not a copy of it (issue 14)
      qp_max_iter, qp_tol            HPIPM's iteration limit and complementarity tolerance ("rti")
      max_iter, ipopt_tol            IPOPT's iteration limit and tolerance
      ipopt_hessian                  "exact" (the paper's IPOPT) or "no_singularity_curvature": the
                                     exact Hessian of the Lagrangian without the (15e) rows' second
                                     derivatives, the costliest part of it (same NLP, same optimum;
                                     about half the solve time with four rows a stage: README)
      time_budget_s                  a solve taking longer fails (-> fallback); None: no budget
      half_turn_seed, half_turn_threshold_rad
                                     at a cold start whose orientation error is within the
                                     threshold of a half turn, seed the first guess with a
                                     rotation in a chosen direction (see half_turn.py)
      reference_jump_m / _rad        a reference that moves more than this is a new task: the
                                     warm start is dropped (a cold start)
      command_tol                    relative tolerance on U before a returned command counts as
                                     outside U (within it the command is clipped onto U)
      codegen, codegen_opt_level     compile the stage functions to C (cached on disk)
    """

    # --- the problem (paper, Section 4)
    tau_s: float = 0.15
    horizon: int = 5
    Q_p: Weight = 2.0
    Q_theta: Weight = 15.0
    S_p: Weight = 2.0
    S_p_collision: Weight | None = 50.0
    S_theta: Weight = 15.0
    R: Weight = 1.0
    joint_limit_margin_rad: float = 0.002
    ee_box_lower_m: tuple[float, float, float] = (-3.0, -3.0, 0.4)
    ee_box_upper_m: tuple[float, float, float] = (3.0, 3.0, 1.43)
    ee_box_margin_m: tuple[float, float, float] = (0.013, 0.013, 0.007)
    ee_box_floor_margin_m: float = 0.013
    eps_manipulability: float = 1e-6
    singularity_margin_factor: float = 2.0
    singularity_substeps: int = 4
    singularity_form: Literal["det", "log_det"] = "log_det"
    singularity_check_factor: float = 1.5
    singularity_check_step_rad: float = 0.002
    singularity_check_brake_s: float = 0.015
    soft_constraints: bool = True
    penalty_box: float = 100.0
    penalty_singularity: float = 100.0
    penalty_collision: float = 100.0
    slack_hessian: float = 1e-2
    collision_avoidance: bool = True
    collision_margin_m: float = 0.015
    collision_self_margin_m: float = 0.01
    collision_substeps: int = 2
    posture_term: bool = True
    collision_rows_self: int = 6
    collision_rows_world: int = 4
    collision_rows_footprint: int = 2
    # --- the solver
    backend: Backend = "rti"
    rti_iterations: int = 10
    rti_step_tol: float = 1e-2
    rti_iteration_budget_s: float | None = 0.013  # 10 iterations with four (15e) rows a stage: README
    rti_keep_iterate: bool = True
    rti_line_search: bool = False
    shift_simulate_tail: bool = False
    rti_step_stages: int | None = 1
    rti_line_search_steps: int = 4
    rti_regularisation: float = 0.0
    rti_cycle_damping: bool = False
    qp_max_iter: int = 50
    qp_tol: float = 1e-10
    max_iter: int = 200
    ipopt_tol: float = 1e-8
    ipopt_hessian: Literal["exact", "no_singularity_curvature"] = "exact"
    time_budget_s: float | None = 0.15
    half_turn_seed: bool = True
    half_turn_threshold_rad: float = 0.35
    reference_jump_m: float = 0.01
    reference_jump_rad: float = 0.02
    command_tol: float = 1e-6
    codegen: bool = True
    codegen_opt_level: Literal["-O0", "-O1", "-O2", "-O3"] = "-O1"

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> ConfigError:
            return ConfigError(f"NmpcConfig '{name}': expected {expected}, got {getattr(self, name)!r}")

        for name in ("tau_s", "eps_manipulability", "rti_step_tol", "qp_tol", "ipopt_tol", "command_tol",
                     "reference_jump_m", "reference_jump_rad", "penalty_box", "penalty_singularity",
                     "penalty_collision", "slack_hessian", "singularity_check_step_rad"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise bad(name, "a finite number > 0")
        if not (isinstance(self.singularity_check_brake_s, (int, float)) and 0.0 <= self.singularity_check_brake_s < self.tau_s):
            raise bad("singularity_check_brake_s", "a number in [0, tau_s)")
        for name in ("horizon", "rti_iterations", "qp_max_iter", "max_iter", "singularity_substeps", "collision_substeps",
                     "collision_rows_self", "collision_rows_world", "collision_rows_footprint", "rti_line_search_steps"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise bad(name, "an integer >= 1")
        if not (isinstance(self.rti_regularisation, (int, float)) and math.isfinite(self.rti_regularisation)
                and self.rti_regularisation >= 0):
            raise bad("rti_regularisation", "a finite number >= 0")
        if self.rti_step_stages is not None and not (isinstance(self.rti_step_stages, int)
                                                     and not isinstance(self.rti_step_stages, bool)
                                                     and self.rti_step_stages >= 1):
            raise bad("rti_step_stages", "an integer >= 1 or None")
        for name in ("time_budget_s", "rti_iteration_budget_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise bad(name, "a number > 0 (s) or None")
        if not (isinstance(self.singularity_margin_factor, (int, float)) and math.isfinite(self.singularity_margin_factor)
                and self.singularity_margin_factor >= 1.0):
            raise bad("singularity_margin_factor", "a finite number >= 1")
        if not (isinstance(self.singularity_check_factor, (int, float))
                and 1.0 <= self.singularity_check_factor <= self.singularity_margin_factor):
            raise bad("singularity_check_factor", "a number in [1, singularity_margin_factor]")
        if not 0.0 < self.half_turn_threshold_rad < math.pi:
            raise bad("half_turn_threshold_rad", "a number in (0, pi)")
        for name in ("collision_margin_m", "collision_self_margin_m", "joint_limit_margin_rad"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise bad(name, "a finite number >= 0 (" + name.rsplit("_", 1)[1] + ")")
        if self.singularity_form not in ("det", "log_det"):
            raise bad("singularity_form", "'det' or 'log_det'")
        if self.ipopt_hessian not in ("exact", "no_singularity_curvature"):
            raise bad("ipopt_hessian", "'exact' or 'no_singularity_curvature'")
        if self.backend not in BACKENDS:
            raise bad("backend", f"one of {', '.join(BACKENDS)}")
        weights = (("Q_p", 3), ("S_p", 3), ("Q_theta", 9), ("S_theta", 9), ("R", 10))
        for name, n in weights + ((("S_p_collision", 3),) if self.S_p_collision is not None else ()):
            d = self._diag(name, n, as_set=True)
            if not np.all(d >= 0) or (name == "R" and not np.all(d > 0)):
                raise bad(name, "non-negative weights (R positive)" )
        lo, hi, margin = (np.asarray(v, float) for v in (self.ee_box_lower_m, self.ee_box_upper_m, self.ee_box_margin_m))
        if lo.shape != (3,) or hi.shape != (3,) or margin.shape != (3,) or not np.all(np.isfinite(np.r_[lo, hi, margin])):
            raise bad("ee_box_lower_m", "three finite numbers each for the box and its margin")
        if np.any(margin < 0) or np.any(lo + margin >= hi - margin):
            raise bad("ee_box_margin_m", "margins >= 0 that leave a non-empty box")
        floor = self.ee_box_floor_margin_m
        if not (isinstance(floor, (int, float)) and math.isfinite(floor) and floor >= 0
                and lo[2] + margin[2] + floor < hi[2] - margin[2]):
            raise bad("ee_box_floor_margin_m", "a margin >= 0 that leaves a non-empty box")

    def _diag(self, name: str, n: int, as_set: bool = False) -> np.ndarray:
        """The weight as a diagonal: the field as set (``as_set``), else the OCP's (S_p: S_p_value)."""
        v = self.S_p_value if name == "S_p" and not as_set else getattr(self, name)
        d = np.full(n, float(v)) if isinstance(v, (int, float)) else np.asarray(v, float).reshape(-1)
        if d.shape != (n,) or not np.all(np.isfinite(d)):
            raise ConfigError(f"NmpcConfig '{name}': expected a scalar or {n} finite numbers, got {v!r}")
        return d

    @property
    def ee_box_backed_off_m(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) of the box the OCP imposes on its predicted stages: the margins applied."""
        margin = np.asarray(self.ee_box_margin_m, float)
        lower = np.asarray(self.ee_box_lower_m, float) + margin
        lower[2] += self.ee_box_floor_margin_m
        return lower, np.asarray(self.ee_box_upper_m, float) - margin

    @property
    def singularity_threshold(self) -> float:
        """det(J J^T) the OCP imposes on its predicted stages: singularity_margin_factor * eps."""
        return self.singularity_margin_factor * self.eps_manipulability

    # weights as diagonals (eq. 13)
    @property
    def Q_p_diag(self) -> np.ndarray:
        return self._diag("Q_p", 3)

    @property
    def Q_theta_diag(self) -> np.ndarray:
        return self._diag("Q_theta", 9)

    @property
    def S_p_value(self) -> Weight:
        """S_p as the OCP uses it: S_p_collision while the collision rows are on and it is set, else S_p."""
        if self.collision_avoidance and self.S_p_collision is not None:
            return self.S_p_collision
        return self.S_p

    @property
    def S_p_diag(self) -> np.ndarray:
        return self._diag("S_p", 3)

    @property
    def S_theta_diag(self) -> np.ndarray:
        return self._diag("S_theta", 9)

    @property
    def R_diag(self) -> np.ndarray:
        return self._diag("R", 10)

    def with_(self, **changes) -> "NmpcConfig":
        """A copy with some fields changed (validated again)."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ConfigError(f"NmpcConfig: unknown key(s) {', '.join(unknown)} (expected one of: {', '.join(sorted(known))})")
        return replace(self, **changes)
