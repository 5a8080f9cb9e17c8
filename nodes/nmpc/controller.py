"""The NMPC as a controller: measured state and reference in, a command in U out, never an exception.

    nmpc = Nmpc(robot, NmpcConfig())                       # builds (and compiles) everything once
    result = nmpc.solve(MeasuredState(base_pose, q, p_world_ee, R_world_ee), (p_ref, R_ref))
    result.u, result.qdot, result.fallback                 # the command and where it came from

Each solve is warm started from the previous solution shifted by one stage. A reference that
moves by more than ``reference_jump_m`` / ``reference_jump_rad`` (or :meth:`Nmpc.reset`)
starts cold: the measured state repeated, zero controls, and the half-turn seed of
:mod:`mmpc.nmpc.half_turn` when the reference is about a half turn away. A :class:`Preview`
(one reference a stage, r(t_k + j tau) of a trajectory, issue 17) moves continuously and
never counts as such a jump.

Failure handling (``result.fallback``):
- ``none``: the solver's first control, checked against U (|H u|_inf <= omega_max,
  |qdot|_inf <= qdot_max) and clipped onto it if it is outside by no more than
  ``command_tol`` (relative; ``result.clipped``), else the solve counts as failed;
- the command must also keep det(J J^T) >= ``singularity_check_factor`` * eps at the next
  instant (exact joint integration) and along the way to it (points ``singularity_check_step_rad``
  apart), or raise it; else the solve counts as failed
  (``Status.SINGULAR_STEP``); and it must bring no covering sphere into contact with the body,
  the floor or an obstacle (``Status.COLLISION_STEP``);
- ``shifted``: the solve failed or overran ``time_budget_s``: the next control of the last
  good solution, if the rest of that plan, simulated from the measured state with the
  prediction model, still meets the OCP's constraints;
- ``zero``: otherwise (or on bad input): zero base twist and joint speeds (always in U).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from mmpc.errors import ConfigError
from mmpc.model.mecanum import scale_to_wheel_limit
from mmpc.model.metrics import integrate_base_pose, u_violation
from mmpc.model.pose import project_so3, rotation_angle
from mmpc.model.obstacles import Obstacle
from mmpc.model.prediction import NU
from mmpc.model.prediction import ControlIndex as UI  # named views of the 10-control (u, qdot)
from mmpc.model.prediction import StateIndex as XI  # named views of the 20-state (p, theta, q, yaw)
from mmpc.model.robot import RobotModel
from mmpc.nmpc.backends import SolveOutcome, Status, make_backend
from mmpc.nmpc.config import NmpcConfig
from mmpc.nmpc.half_turn import half_turn_controls, half_turn_direction
from mmpc.nmpc.ocp import NmpcOcp

__all__ = ["Nmpc", "MeasuredState", "CheckedState", "Reference", "Preview", "NmpcResult", "Fallback", "integrate_base_pose"]

Fallback = Literal["none", "shifted", "zero"]


@dataclass(frozen=True)
class MeasuredState:
    """What the NMPC is given each period (world = odom frame)."""
    base_pose: np.ndarray    # (x_m, y_m, yaw_rad) of base_link
    q: np.ndarray            # (7,) arm joint angles, rad
    p_world_ee: np.ndarray   # (3,) m
    R_world_ee: np.ndarray   # (3, 3)


@dataclass(frozen=True)
class CheckedState(MeasuredState):
    """A measured state checked where it entered the process, once: finite float arrays of the sizes
    above, R_world_ee on SO(3) (the planner's ``mmpc.planner.feedback.measured_state``). ``Nmpc``
    does not check it again; any other ``MeasuredState`` it checks itself."""


@dataclass(frozen=True)
class Reference:
    p_world_ee: np.ndarray   # (3,) m
    R_world_ee: np.ndarray   # (3, 3)


@dataclass(frozen=True)
class Preview:
    """One reference a stage, r_0..r_N (a trajectory sampled at t_k + j tau): the OCP's cost (13)
    weighs stage k's error against r_k. Continuous in time: never a reference jump."""
    p_world_ee: np.ndarray   # (N+1, 3) m
    R_world_ee: np.ndarray   # (N+1, 3, 3)


@dataclass(frozen=True)
class NmpcResult:
    u: np.ndarray                      # (3,) base twist in base_link: forward m/s, left m/s, yaw rad/s
    qdot: np.ndarray                   # (7,) rad/s
    fallback: Fallback
    status: int                        # Status: 0 solved, else why the fallback was used
    status_text: str
    iterations: int
    solve_time_s: float                # wall time of the whole solve() call
    solve_cpu_time_s: float            # CPU time of this process during it (the load of other processes excluded)
    cost: float                        # J of eq. (13) at the solution (nan on failure)
    backend: str
    predicted_p_world_ee: np.ndarray   # (N+1, 3) the predicted ee path (the measured state repeated on failure)
    predicted_theta: np.ndarray        # (N+1, 9) the predicted f(R_world_ee) (Euler-integrated: not on SO(3))
    planned_controls: np.ndarray       # (N, 10) the plan [u, qdot] per stage (row 0 is the command)
    clipped: bool = False              # the solver's command was (slightly) outside U and was clipped
    u_violation: float = 0.0           # how far (relative) the solver's command was outside U
    cold_start: bool = False
    half_turn_seed: bool = False
    converged: bool = False            # the backend reached a KKT point to its tolerance
    step_fraction: float = 1.0         # the part of the solver's first control sent (Nmpc._safe_step)

    @property
    def predicted_R_world_ee(self) -> np.ndarray:
        """(N+1, 3, 3) the predicted orientations, projected onto SO(3) (computed when asked)."""
        theta = np.asarray(self.predicted_theta, float)
        return project_so3(theta.reshape(-1, 3, 3).transpose(0, 2, 1))  # row k: mat_from_vec9(theta[k])

    @property
    def success(self) -> bool:
        return self.status == Status.SOLVED

    @property
    def command(self) -> np.ndarray:
        return np.concatenate([self.u, self.qdot])


@dataclass
class _Plan:
    """The last good solution, for the shifted fallback."""
    U: np.ndarray        # (N, 10)
    age: int = 0         # solves since it was computed


class Nmpc:
    """The OCP of eq. (15) and one backend, built once; ``solve`` once a control period."""

    #: Every command ``solve`` returns lies in U (clipped onto it, a fraction of it, or zero):
    #: the planner does not check it again (``mmpc.planner.core.Controller``).
    commands_in_U = True

    def __init__(self, robot: RobotModel, config: NmpcConfig | None = None):
        t0 = time.perf_counter()
        self.robot = robot
        self.config = config = config if config is not None else NmpcConfig()
        self.ocp = ocp = NmpcOcp(robot, config)
        self.backend = make_backend(ocp, config)
        if hasattr(self.backend, "prepare"):
            self.backend.prepare(config.time_budget_s)
        self.N = ocp.N
        # buffers, allocated once
        self._lbw, self._ubw = ocp.lbw.copy(), ocp.ubw.copy()
        self._w = np.zeros(ocp.nw)
        self._lam_g = np.zeros(self.backend.lbg.shape[0])
        self._lam_w = np.zeros(ocp.nw)
        self._warm = False
        self._plan: _Plan | None = None
        self._ref: tuple[np.ndarray, np.ndarray] | None = None
        self._predict = ocp.model.f_mm_fn
        self._obstacles: tuple[Obstacle, ...] = ()
        self._posture: tuple[np.ndarray, float, float] | None = None   # (q_ref rad, w_q, s_pose): posture term
        # the next-instant checks' points along a period's joint path (_path_min): at most
        # singularity_check_step_rad apart at full speed, the OCP's substeps among them
        M = config.singularity_substeps
        reach_rad = config.tau_s * float(np.max(ocp.qdot_max_rad_s))
        K = M * max(1, math.ceil(reach_rad / config.singularity_check_step_rad / M))
        self._path_s = np.arange(K + 1) / K                      # 0 (the measured q), ..., 1 (the next instant)
        self._sing, self._sing_path = ocp.sx.singularity, ocp.sx.singularity.map(K + 1)
        # the stop check's points (_stop_keeps_manipulability): 0 < t <= singularity_check_brake_s after
        # the next instant, as dense; c at the plant's eps, in the units of the (15e) function
        J = max(1, math.ceil(config.singularity_check_brake_s * float(np.max(ocp.qdot_max_rad_s))
                             / config.singularity_check_step_rad))
        self._stop_t_s = config.singularity_check_brake_s * np.arange(1, J + 1) / J
        self._sing_stop = ocp.sx.singularity.map(J)
        eps = config.eps_manipulability
        self._c_eps = float(np.log(eps)) if config.singularity_form == "log_det" else eps
        if config.codegen:   # the checks' functions in C (numeric calls only: 5-10x the SX virtual machine)
            self._compile_checks(K)
        #: CPU s of the last solve's parts (broad phase, the backend's PROFILE_KEYS, the next-instant
        #: checks of _safe_step); ``mmpc bench --profile`` tabulates them
        self.profile: dict[str, float] = {}
        self.build_time_s = time.perf_counter() - t0

    def _compile_checks(self, K: int) -> None:
        """c(q), c along a period's path (K + 1 points) and the self rows at 3 points, compiled to C
        (cached on disk like the stage functions): the next-instant checks and the broad phase call
        them each solve."""
        from mmpc.nmpc.codegen import compile_functions

        col = self.ocp.collision
        fns = [self._sing, self._sing_path, self._sing_stop] + ([col.self_map] if col is not None else [])
        ext, _ = compile_functions("mmpc_checks", fns, self.config.codegen_opt_level, jacobians=False)
        self._sing, self._sing_path = ext[self._sing.name()], ext[self._sing_path.name()]
        self._sing_stop = ext[self._sing_stop.name()]
        if col is not None:
            col.self_map = ext[col.self_map.name()]

    def set_obstacles(self, obstacles) -> None:
        """The obstacles the OCP avoids from the next solve on: parameters of the broad phase's rows,
        never a rebuild. Raises ConfigError beyond MAX_OBSTACLES or on an item that is not an
        Obstacle. Without collision avoidance the set is kept and ignored."""
        from mmpc.nmpc.collision_rows import obstacle_parameters

        obstacle_parameters(obstacles)          # validates
        self._obstacles = tuple(obstacles)

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        return self._obstacles

    def set_posture(self, q_ref: np.ndarray | None, weight: float = 0.0, pose_scale: float = 1.0) -> None:
        """The OCP's posture term w_q |q_k - q_ref|^2 from the next solve on, with the pose terms of
        (13) scaled by ``pose_scale`` (None or weight 0: off, the OCP of eq. 15 as it is). Raises
        ConfigError without ``posture_term`` or on a bad value."""
        if q_ref is None or weight == 0.0:
            self._posture = None
            return
        q = np.asarray(q_ref, float).reshape(-1)
        if not self.ocp.posture:
            raise ConfigError("Nmpc.set_posture: NmpcConfig 'posture_term' is false (the OCP has no posture term)")
        if q.shape != (7,) or not np.all(np.isfinite(q)) or not (math.isfinite(weight) and weight > 0.0) \
                or not (math.isfinite(pose_scale) and pose_scale >= 0.0):
            raise ConfigError(f"Nmpc.set_posture: expected 7 finite joint angles, a weight > 0 and a pose scale >= 0, "
                              f"got {q_ref!r}, {weight!r}, {pose_scale!r}")
        self._posture = (q.copy(), float(weight), float(pose_scale))

    @property
    def posture(self) -> tuple[np.ndarray, float, float] | None:
        return self._posture

    @property
    def compile_info(self):
        return self.backend.compile_info

    def reset(self) -> None:
        """Forget the warm start and the last good plan (the next solve starts cold)."""
        self._warm = False
        self._plan = None

    # ------------------------------------------------------------------ the control step
    def solve(self, measured: MeasuredState, reference) -> NmpcResult:
        """One control period. Never raises: failures come back as a fallback command."""
        t0 = (time.perf_counter(), time.process_time())
        try:
            return self._solve(measured, reference, t0)
        except Exception as exc:  # noqa: BLE001 - the loop must go on; say what happened
            self._warm = False    # the buffers may be half-written: start the next solve cold
            self._plan = None
            return self._zero_result(t0, Status.EXCEPTION, f"{type(exc).__name__}: {exc}", measured, reference)

    def _solve(self, measured: MeasuredState, reference, t0: tuple[float, float]) -> NmpcResult:
        cfg, ocp = self.config, self.ocp
        P_ref, R_refs = _reference_stages(reference, self.N + 1)   # (N+1, 3), (N+1, 3, 3)
        x_hat = _state(measured)
        if x_hat is None or P_ref is None or R_refs is None:   # (both None together)
            return self._zero_result(t0, Status.BAD_INPUT, "measured state or reference not finite / wrong size",
                                     measured, reference)
        p_ref, R_ref = P_ref[0], R_refs[0]                          # the reference now (stage 0)
        cold = not self._warm or (not isinstance(reference, Preview) and self._reference_moved(p_ref, R_ref))
        self._ref = (p_ref, R_ref)
        seeded = False
        if cold:
            self._plan = None
            seeded = self._cold_guess(x_hat, measured, R_ref)
        else:
            self._shift_guess()
        ocp.set_initial_state(self._lbw, self._ubw, x_hat)
        self._set_first_substep_bounds(x_hat)
        self._w[ocp.x_slice(0)] = x_hat
        collision_params = None
        c0 = time.process_time()
        if ocp.collision is not None:   # broad phase: the nearest candidate rows over the first guess
            X_guess, _ = ocp.unpack(self._w)
            collision_params = ocp.collision.select(X_guess, self._obstacles)
        self.profile = {"broad_phase_s": time.process_time() - c0}
        p = ocp.parameters(P_ref, R_refs, collision_params, self._posture)
        budget = cfg.time_budget_s
        out = self.backend.solve(self._w, self._lam_g, self._lam_w, self._lbw, self._ubw, p, budget)
        self.profile.update(getattr(self.backend, "profile", {}))
        status, text = out.status, out.status_text
        if status == Status.SOLVED and budget is not None and time.perf_counter() - t0[0] > budget:
            status, text = Status.TIME_BUDGET, f"{text}; took longer than the budget {budget:g} s"
        u_cmd, violation, clipped = None, 0.0, False
        if status == Status.SOLVED:
            u_cmd, violation = self._command_in_U(out.w[ocp.u_slice(0)])
            if u_cmd is None:
                status, text = Status.OUTSIDE_U, f"command outside U by {violation:.3g} (relative)"
            clipped = violation > 0.0
        if status == Status.SOLVED:
            assert u_cmd is not None                                  # SOLVED: _command_in_U gave one
            c0 = time.process_time()
            u_cmd, fraction, status, text = self._safe_step(x_hat, measured, u_cmd, text)
            self.profile["safe_step_s"] = time.process_time() - c0
        if status != Status.SOLVED:
            return self._fallback(t0, status, text, out, x_hat, measured, p_ref, R_ref, cold, seeded)
        # success: keep the solution as the warm start and as the plan for the fallback
        self._w[:], self._lam_g[:], self._lam_w[:] = out.w, out.lam_g, out.lam_w
        self._warm = True
        X, U = ocp.unpack(out.w)
        self._plan = _Plan(U.copy(), 0)
        return self._result(t0, u_cmd, "none", status, text, out.iterations, out.cost, X, U, measured, p_ref, R_ref,
                            clipped=clipped, violation=violation, cold=cold, seeded=seeded, converged=out.converged,
                            step_fraction=fraction)

    # ------------------------------------------------------------------ warm and cold starts
    def _reference_moved(self, p_ref: np.ndarray, R_ref: np.ndarray) -> bool:
        if self._ref is None:
            return True
        p_old, R_old = self._ref
        return (float(np.linalg.norm(p_ref - p_old)) > self.config.reference_jump_m
                or rotation_angle(R_ref, R_old) > self.config.reference_jump_rad)

    def _shift_guess(self) -> None:
        """Shift the previous solution by one stage: [x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N, u_{N-1}, x_N+],
        the last control repeated and, with ``shift_simulate_tail``, the new last state its model
        successor x_N+ = f_mm(x_N, u_{N-1}) (eq. 11; joints clipped into their limits), so that the
        last defect starts at zero; else x_N repeated.

        Multipliers are not shifted: neither HPIPM nor IPOPT (without warm_start_init_point)
        reads them."""
        ocp = self.ocp
        n = ocp.block
        self._w[: -n] = self._w[n:].copy()
        if self.config.shift_simulate_tail:
            last = ocp.x_slice(self.N)
            x_prev, u_prev = self._w[ocp.x_slice(self.N - 1)], self._w[ocp.u_slice(self.N - 1)]
            x_next = np.asarray(self._predict(x_prev, u_prev, self.config.tau_s)).ravel()
            x_next[XI.q] = np.clip(x_next[XI.q], ocp.q_lower, ocp.q_upper)
            self._w[last] = x_next

    def _cold_guess(self, x_hat: np.ndarray, measured: MeasuredState, R_ref: np.ndarray) -> bool:
        """The measured state repeated, zero controls; with the half-turn seed if it applies."""
        cfg, ocp = self.config, self.ocp
        X = np.tile(x_hat, (self.N + 1, 1))
        U = np.zeros((self.N, NU))
        seeded = False
        if cfg.half_turn_seed:
            choice = half_turn_direction(measured_R(measured), R_ref, np.asarray(measured.q, float),
                                         float(measured.base_pose[2]), self.robot, cfg.half_turn_threshold_rad)
            if choice is not None:
                U = half_turn_controls(choice[0], self.N, ocp.qdot_max_rad_s)
                for k in range(self.N):
                    X[k + 1] = np.asarray(self._predict(X[k], U[k], cfg.tau_s)).ravel()
                seeded = True
        ocp.pack(X, U, out=self._w)
        self._lam_g[:] = 0.0
        self._lam_w[:] = 0.0
        return seeded

    # ------------------------------------------------------------------ U and the fallbacks
    def _command_in_U(self, u_full: np.ndarray) -> tuple[np.ndarray | None, float]:
        """(command clipped onto U, relative violation before clipping); None if beyond command_tol."""
        ocp = self.ocp
        u, qdot = np.array(u_full[UI.u], float), np.array(u_full[UI.qdot], float)
        violation = max(u_violation(ocp.H, ocp.omega_max_rad_s, ocp.qdot_max_rad_s, u, qdot), 0.0)
        if not violation <= self.config.command_tol:  # also a non-finite command (inf)
            return None, violation
        # onto U exactly (a hair inside, so rounding in H u cannot push a wheel over)
        qdot = np.clip(qdot, -ocp.qdot_max_rad_s, ocp.qdot_max_rad_s)
        u = scale_to_wheel_limit(ocp.H, u, ocp.omega_max_rad_s * (1.0 - 1e-12))
        return np.concatenate([u, qdot]), violation

    def _first_period_floor(self, c0: float) -> float:
        """Lower bound of (15e) inside the first period: c_min, or, from a state already under
        it, that state's value (do not go lower; x_1 must still reach c_min)."""
        c_min = self.ocp.c_min
        return c_min if c0 >= c_min else c0 - 1e-6 * abs(c_min)

    def _set_first_substep_bounds(self, x_hat: np.ndarray) -> None:
        rows = self.ocp.first_substep_rows
        if rows.size:
            floor = self._first_period_floor(float(self._sing(x_hat[XI.q])))
            self.backend.lbg[rows] = self.ocp.sing_scale * floor

    #: Fractions of the solver's first control tried, in order, when the whole of it fails the
    #: next-instant checks: U is convex and holds 0, so each is in U; a shorter step along the
    #: solver's direction stays where the linearisation is accurate.
    STEP_FRACTIONS = (1.0, 0.5, 0.25, 0.125, 0.0625)

    def _safe_step(self, x_hat: np.ndarray, measured: MeasuredState, u_cmd: np.ndarray,
                   text: str) -> tuple[np.ndarray, float, Status, str]:
        """The largest fraction of the command that keeps (15e) and makes no contact at the next
        instant (a backtracking line search on the first control), else its base twist alone with
        the arm held (when that makes no contact and keeps the box), or the reason none does.

        Near a start just above the singularity threshold the linearised det(J J^T) is a poor
        guide over a whole period: the full first control of a far goal can cross the threshold
        while half of it does not; the next solve then starts from a state the linearisation
        fits better (issue 18: such goals used to freeze, every full command refused)."""
        for alpha in self.STEP_FRACTIONS:
            u = u_cmd if alpha == 1.0 else alpha * u_cmd
            if not self._step_keeps_manipulability(x_hat, u):
                why = Status.SINGULAR_STEP, "command would take det(J J^T) below the OCP's threshold at the next instant"
                continue
            if not self._stop_keeps_manipulability(x_hat, u):
                why = Status.SINGULAR_STEP, "a stop after the command would leave det(J J^T) below eps (drives braking)"
                continue
            if (hit := self._step_collides(x_hat, measured, u)) is not None:
                why = Status.COLLISION_STEP, f"command would make a contact at the next instant ({hit})"
                continue
            return u, alpha, Status.SOLVED, text if alpha == 1.0 else f"{text}; first control scaled by {alpha:g} ({why[1]})"
        # The base's twist alone, the arm held: det(J J^T) depends on q only, so this keeps (15e)
        # exactly. Why (pedestal goals 31 and 43, issue 18): far from the goal the arm, stretched to
        # the elbow's singular set, is planned across it between the OCP's substeps while the base
        # drives at full speed; every fraction of that crosses, the zero command leaves the state and
        # so the next plan as they were, and the robot froze 1.6 m from the goal for good.
        base_only = np.concatenate([u_cmd[UI.u], np.zeros(NU - 3)])
        if np.any(base_only[UI.u] != 0.0) and self._base_step_helps(x_hat, measured, base_only) \
                and self._step_collides(x_hat, measured, base_only) is None:
            return base_only, 0.0, Status.SOLVED, f"{text}; the base's twist only, the arm held ({why[1]})"
        return u_cmd, 0.0, why[0], why[1]

    #: the base's twist alone must bring the end effector at least this much closer to the goal in
    #: a period (at full speed it moves 11 mm): else it is no step toward the goal (a base planned
    #: together with an arm motion can drive the tool away without it) and the fallback answers
    BASE_STEP_MIN_PROGRESS_M = 1e-3

    def _base_step_helps(self, x_hat: np.ndarray, measured: MeasuredState, u_cmd: np.ndarray) -> bool:
        """Does the arm-held command bring the end effector closer to the reference (by
        BASE_STEP_MIN_PROGRESS_M) at the next instant, and keep it in the OCP's backed-off box (15c)
        or at least not further out (exact base integration and FK)?"""
        ocp = self.ocp
        base1 = integrate_base_pose(np.asarray(measured.base_pose, float), u_cmd[UI.u], self.config.tau_s)
        p1, _ = self.robot.fk_world_ee(base1, x_hat[XI.q] + self.config.tau_s * u_cmd[UI.qdot])
        p0, p_ref = x_hat[XI.p], self._ref[0] if self._ref is not None else x_hat[XI.p]
        if not np.linalg.norm(p1 - p_ref) <= np.linalg.norm(p0 - p_ref) - self.BASE_STEP_MIN_PROGRESS_M:
            return False
        out = lambda p: np.maximum(ocp.box_lower_m - p, 0.0) + np.maximum(p - ocp.box_upper_m, 0.0)  # noqa: E731
        return bool(np.all(out(p1) <= out(p0) + 1e-9))

    def _stop_keeps_manipulability(self, x_hat: np.ndarray, u_cmd: np.ndarray) -> bool:
        """Would the arm, stopped at the next instant (the zero command is always the last fallback),
        keep det(J J^T) >= eps while its drives brake: at q0 + (tau + t) qdot, 0 < t <=
        ``singularity_check_brake_s``, points at most ``singularity_check_step_rad`` apart at full
        speed (or no lower than now, when already under eps)?

        Why (paper goal 23 of random_1.yaml, S_p 50, issue 13): a full-speed command landed on the OCP's
        bound (2 eps) 7 mrad from the elbow's singular set; the next solve was refused, the zero command
        answered, and the braking drives ran q4 on by 1.2 mrad: det 9.6e-7 < eps for the whole period at
        the plant. A command that cannot be stopped above eps is scaled down instead (``_safe_step``)."""
        cfg, ocp = self.config, self.ocp
        if cfg.singularity_check_brake_s <= 0.0:
            return True
        q0, qdot = x_hat[XI.q], u_cmd[UI.qdot]
        q1 = q0 + cfg.tau_s * qdot
        c = np.nan_to_num(np.asarray(self._sing_stop(q1[:, None] + qdot[:, None] * self._stop_t_s[None, :]), float),
                          nan=-np.inf)
        floor = min(self._c_eps, float(self._sing(q0)))
        return float(np.min(c)) >= floor - 1e-6 * abs(ocp.c_min)

    def _step_keeps_manipulability(self, x_hat: np.ndarray, u_cmd: np.ndarray) -> bool:
        """Does the command keep det(J J^T) >= singularity_check_factor * eps at the next instant?

        The arm's joints integrate exactly (q + tau qdot), so this checks the real next state,
        not the model's. A real-time iteration cut off by its time budget can return a first
        control that its linearisation accepted but the nonlinear constraint does not; the
        fallback answers instead. A command that raises det(J J^T) is always accepted (the
        robot may start below the threshold, or be pushed there). The same between the two
        instants, at the OCP's substeps. The OCP's own threshold (2 eps) is soft: between the
        two its penalty has weighed the step."""
        ocp = self.ocp
        q0 = x_hat[XI.q]
        c = self._path_values(q0, self.config.tau_s * u_cmd[UI.qdot])
        c0, c1 = float(c[0]), float(c[-1])
        slack = 1e-6 * abs(ocp.c_min)        # solver tolerance on an active constraint
        floor = min(ocp.c_check, c0)          # and between: the joints move on a straight line
        if c.size > 2 and float(np.min(c[1:-1])) < floor - slack:
            return False
        return c1 >= ocp.c_check - slack or c1 >= c0

    def _path_values(self, q0: np.ndarray, dq_rad: np.ndarray) -> np.ndarray:
        """The (15e) function c(q) on the straight joint path q0 + s dq_rad, s = 0 (q0), ..., 1 (the end),
        at points at most ``singularity_check_step_rad`` apart at full speed (the OCP's substeps among
        them); one call.

        Why so dense (paper scenario 8 with S_p 50, issue 13): at 0.5 rad/s a commanded path crossed
        the arm's singular set between the 37.5 ms substeps, det(J J^T) 4e-12 at the plant between
        samples of 1.7e-6 and more. A non-finite value (log of a det rounded below 0) counts as -inf."""
        c = np.asarray(self._sing_path(q0[:, None] + dq_rad[:, None] * self._path_s[None, :]), float).ravel()
        return np.nan_to_num(c, nan=-np.inf)

    def _path_min(self, q0: np.ndarray, dq_rad: np.ndarray) -> float:
        """The least c(q) strictly inside the path of :meth:`_path_values` (inf if it has no inner point)."""
        c = self._path_values(q0, dq_rad)
        return float(np.min(c[1:-1])) if c.size > 2 else math.inf

    def _tail_feasible(self, x_hat: np.ndarray, U_tail: np.ndarray) -> bool:
        """Does the plan's remaining controls, from x_hat with the model, meet the OCP's hard
        constraints and the controller's checks (det, no contact)?"""
        ocp, cfg = self.ocp, self.config
        x = x_hat
        sing = self._sing
        floor = min(ocp.c_check, float(sing(x_hat[XI.q])))
        for u in U_tail:
            if self._command_in_U(u)[0] is None:
                return False
            if self._path_min(x[XI.q], cfg.tau_s * u[UI.qdot]) < floor:
                return False
            floor = ocp.c_check
            x = np.asarray(self._predict(x, u, cfg.tau_s)).ravel()
            q, p = x[XI.q], x[XI.p]
            if np.any(q < ocp.q_lower) or np.any(q > ocp.q_upper):
                return False
            if np.any(p < ocp.box_lower_m) or np.any(p > ocp.box_upper_m):
                return False
            if not float(sing(q)) >= ocp.c_check:
                return False
            if ocp.collision is not None and np.any(self._contact_rows(x, [q]) < 0.0):
                return False
        return True

    def _contact_rows(self, x: np.ndarray | None, q_points: list[np.ndarray]) -> np.ndarray:
        """Clearances (cm) of the covering spheres over every candidate row (margin NOT included:
        < 0 is a contact): the self rows at each of q_points, the obstacle rows at state x."""
        col = self.ocp.collision
        assert col is not None                                        # called with the collision rows only
        parts = [col.self_clearances(q_points).ravel() + 100.0 * col.self_margin_m]
        if self._obstacles and x is not None:
            sph, cir = col.world_clearances(x, self._obstacles)
            parts += [100.0 * sph.ravel(), 100.0 * cir.ravel()]
        return np.concatenate(parts)

    def _step_collides(self, x_hat: np.ndarray, measured: MeasuredState, u_cmd: np.ndarray) -> str | None:
        """None if the command keeps every covering sphere off the bodies and obstacles at the next
        instant (exact integration: q + tau qdot, the base pose for the held twist; the self rows
        also at the substeps before it), else the first row it would bring into contact. A row
        already in contact may not get worse."""
        ocp = self.ocp
        col = ocp.collision
        if col is None:
            return None
        tau, Mc = self.config.tau_s, self.config.collision_substeps
        q0 = x_hat[XI.q]
        q1 = q0 + tau * u_cmd[UI.qdot]
        margin_cm = 100.0 * col.self_margin_m
        rows = col.self_clearances([q0] + [q0 + (j / Mc) * (q1 - q0) for j in range(1, Mc + 1)]) + margin_cm
        now, nxt = np.tile(rows[0], Mc), rows[1:].ravel()
        if self._obstacles:
            base1 = integrate_base_pose(np.asarray(measured.base_pose, float), u_cmd[UI.u], tau)
            p1, R1 = self.robot.fk_world_ee(base1, q1)
            x1 = np.concatenate([p1, R1.reshape(9, order="F"), q1, [base1[2]]])
            now = np.concatenate([now, *(100.0 * v.ravel() for v in col.world_clearances(x_hat, self._obstacles))])
            nxt = np.concatenate([nxt, *(100.0 * v.ravel() for v in col.world_clearances(x1, self._obstacles))])
        bad = np.flatnonzero((nxt < -1e-3) & (nxt < now - 1e-6))
        if bad.size == 0:
            return None
        i = int(bad[np.argmin(nxt[bad])])
        name = col.labels[i % col.n_self] if i < Mc * col.n_self else "an obstacle"
        return f"{name} {nxt[i] / 100.0:+.3f} m"

    def _fallback(self, t0, status, text, out: SolveOutcome, x_hat, measured, p_ref, R_ref, cold, seeded) -> NmpcResult:
        plan = self._plan
        self._warm = False   # the failed iterate is no warm start; the next solve starts from the plan or cold
        if plan is not None:
            plan.age += 1
            if plan.age < self.N and self._tail_feasible(x_hat, plan.U[plan.age:]) \
                    and self._stop_keeps_manipulability(x_hat, plan.U[plan.age]):
                u_cmd, _ = self._command_in_U(plan.U[plan.age])
                # warm start the next solve from the rest of the plan
                X = np.tile(x_hat, (self.N + 1, 1))
                U = np.vstack([plan.U[plan.age:], np.repeat(plan.U[-1:], plan.age, axis=0)])
                for k in range(self.N):
                    X[k + 1] = np.asarray(self._predict(X[k], U[k], self.config.tau_s)).ravel()
                self.ocp.pack(X, U, out=self._w)
                self._lam_g[:] = 0.0
                self._lam_w[:] = 0.0
                self._warm = True
                return self._result(t0, u_cmd, "shifted", status, text, out.iterations, float("nan"), X, U,
                                    measured, p_ref, R_ref, cold=cold, seeded=seeded)
            self._plan = None
        return self._zero_result(t0, status, text, measured, (p_ref, R_ref), iterations=out.iterations,
                                 cold=cold, seeded=seeded)

    # ------------------------------------------------------------------ results
    def _result(self, t0, u_cmd, fallback, status, text, iterations, cost, X, U, measured, p_ref, R_ref, *,
                clipped=False, violation=0.0, cold=False, seeded=False, converged=False,
                step_fraction=1.0) -> NmpcResult:
        return NmpcResult(  # the times last (keywords are evaluated in order): the whole solve() call
            u=u_cmd[UI.u].copy(), qdot=u_cmd[UI.qdot].copy(), fallback=fallback, status=int(status), status_text=text,
            iterations=int(iterations), cost=float(cost),
            backend=self.backend.name, predicted_p_world_ee=X[:, XI.p].copy(),
            predicted_theta=X[:, XI.theta].copy(), planned_controls=np.vstack([u_cmd, U[1:]]), clipped=clipped,
            u_violation=float(violation), cold_start=cold,
            half_turn_seed=seeded, converged=converged, step_fraction=step_fraction,
            solve_time_s=time.perf_counter() - t0[0], solve_cpu_time_s=time.process_time() - t0[1])

    def _zero_result(self, t0, status, text, measured, reference, iterations: int = 0, cold: bool = False,
                     seeded: bool = False) -> NmpcResult:
        N = self.N
        try:
            p_meas = np.asarray(measured.p_world_ee, float).reshape(3)
            R_meas = measured_R(measured)
        except Exception:  # noqa: BLE001 - bad input: report what we can
            p_meas, R_meas = np.full(3, np.nan), np.eye(3)
        return NmpcResult(  # the times last (keywords are evaluated in order): the whole solve() call
            u=np.zeros(3), qdot=np.zeros(7), fallback="zero", status=int(status), status_text=text,
            iterations=int(iterations), cost=float("nan"),
            backend=self.backend.name, predicted_p_world_ee=np.tile(p_meas, (N + 1, 1)),
            predicted_theta=np.tile(R_meas.reshape(9, order="F"), (N + 1, 1)), planned_controls=np.zeros((N, 10)),
            cold_start=cold, half_turn_seed=seeded,
            solve_time_s=time.perf_counter() - t0[0], solve_cpu_time_s=time.process_time() - t0[1])


# ---------------------------------------------------------------------- input helpers
def measured_R(measured: MeasuredState) -> np.ndarray:
    return np.asarray(measured.R_world_ee, float).reshape(3, 3)


def _state(measured: MeasuredState) -> np.ndarray | None:
    """x_hat = [p_world_ee, f(R_world_ee), q, yaw] (the prediction state, eq. 11), or None if invalid."""
    if isinstance(measured, CheckedState):   # checked at the process's boundary: not again
        return np.concatenate([measured.p_world_ee, measured.R_world_ee.reshape(9, order="F"), measured.q,
                               measured.base_pose[2:3]])
    try:
        p = np.asarray(measured.p_world_ee, float).reshape(3)
        R = measured_R(measured)
        q = np.asarray(measured.q, float).reshape(7)
        yaw = float(np.asarray(measured.base_pose, float).reshape(3)[2])
    except (TypeError, ValueError, AttributeError):
        return None
    x = np.concatenate([p, R.reshape(9, order="F"), q, [yaw]])
    return x if np.all(np.isfinite(x)) else None


def _reference_stages(reference, n: int | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(P (n, 3), R (n, 3, 3)) of a Reference, a Preview or a (p, R) pair (one pose: every stage);
    (None, None) if not finite or of a wrong size. n None: as many stages as given."""
    try:
        if isinstance(reference, (Reference, Preview)):
            p, R = reference.p_world_ee, reference.R_world_ee
        else:
            p, R = reference
        P = np.asarray(p, float).reshape(-1, 3)
        Rs = np.asarray(R, float).reshape(-1, 3, 3)
    except (TypeError, ValueError):
        return None, None
    if P.shape[0] != Rs.shape[0] or (n is not None and P.shape[0] not in (1, n)):
        return None, None
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(Rs))):
        return None, None
    if n is not None and P.shape[0] == 1:
        P, Rs = np.repeat(P, n, axis=0), np.repeat(Rs, n, axis=0)
    return P, Rs
