"""The optimal control problem of eq. (15), transcribed by multiple shooting into one NLP.

    minimise    f(w; p)                      objective (13) with the orientation error (14),
                                             + the exact (L1) penalty of the soft rows' slacks
    over        w = [x_0, u_0, s_0, x_1, u_1, s_1, ..., x_{N-1}, u_{N-1}, s_{N-1}, x_N]
    subject to  lbg <= g(w) <= ubg           dynamics (15b), wheel speeds (15d), the state rows:
                                             ee box (15c), singularity (15e), collisions
                lbw <= w <= ubw              joint speeds (15d), joint limits (15c), s >= 0,
                                             and the boundary condition x_0 = x_hat

x is the prediction state of eq. (11) (``mmpc.model.prediction``: p_world_ee, theta =
f(R_world_ee), q, base yaw; 20 numbers), u the control (base twist, joint speeds; 10), s the
slacks of stage k's soft rows. The parameter p = [r_0, ..., r_N, q_ref, w_q, obstacle slots], r_k =
[p_ref,k (3), f(R_ref,k) (9)], holds one reference a stage (the preview of a trajectory, issue 17; a
set point is the same pose at every stage), the posture term's target, weight and pose scale
(``posture_term``: w_q |q_k - q_ref|^2 added over the stages 1..N and the pose terms of (13) scaled
by s_pose; w_q = 0 and s_pose = 1 unless the planner's posture recovery sets them)
and the obstacles, set before each solve; the measured state x_hat enters through the bounds of x_0.

**Soft state rows** (``soft_constraints``, issue 18): each state row is scaled to O(1)
(log det(J J^T) in nepers, or det / eps; distances and the box in cm) and softened,
``row + s >= lb`` with s >= 0 and the cost rho s + mu s^2 / 2: an exact penalty (rho above
the rows' multipliers), so the optimum of a feasible problem is unchanged and a linearisation
that is slightly infeasible still has a best step. One slack per row kind and time point
(L1 over them; within one kind at one instant the rows share it). Hard stay what the plant
needs: U (wheel speeds as rows, joint speeds as bounds) and the joint limits of x_1..x_N (and
the box's x, y faces at +-3 m, bounds: no start comes near them; rows would cost solve time).
The rows of period k (its substeps and its end point x_{k+1}) are written on stage k, the end
point as f_mm(x_k, u_k) (= x_{k+1} by the hard defect: the same NLP): so every stage k < N
carries its slacks among its controls and the terminal stage only bounds, which is the stage
structure HPIPM takes (CasADi's hpipm interface refuses controls on the terminal stage).
With ``soft_constraints: False`` the rows are hard and where they were (the box as bounds,
(15e) on x_1..x_N): the OCP of before issue 18.

One definition feeds both backends: :meth:`NmpcOcp.constraints` takes the stage functions as
arguments, so IPOPT gets it in SX with the symbolic model and the real-time iteration gets
it in MX with the same functions compiled to C; ``tests/test_nmpc_ocp.py`` checks that both
give the same g and Jacobian. The constraint order is the one structure-exploiting QP
solvers need (per stage: the dynamics defect, then that stage's path constraints).

Departures from the paper, all in robot.md or the README:
- (15e) uses the 6x7 geometric Jacobian J (J_a J_a^T of the paper is singular), and it is
  imposed on the predicted instants only: x_0 is measured, not decided; with a margin,
  det >= ``singularity_margin_factor`` * eps (the plant's monitor keeps eps); and between the
  stages too, at ``singularity_substeps`` points of each period.
- (15c) the ee box is imposed on the predicted stages, backed off by ``ee_box_margin_m``
  (the Euler model's worst one-step error) and its floor by ``ee_box_floor_margin_m`` more
  (the drives' lag braking against gravity), so the plant stays inside the real box.
- collisions (issue 13, ``collision_avoidance``): ``mmpc.nmpc.collision_rows``.
- the base yaw is a 20th state (robot.md item 5), unconstrained.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeVar

import casadi as ca
import numpy as np

from mmpc.errors import ConfigError
from mmpc.model.collision import collision_model
from mmpc.model.prediction import NU, NX, PredictionModel, PredictionState
from mmpc.model.prediction import ControlIndex as UI  # named views of the 10-control (u, qdot)
from mmpc.model.prediction import StateIndex as XI  # named views of the 20-state (p, theta, q, yaw)
from mmpc.model.robot import RobotModel
from mmpc.model.symbolic import SymbolicKinematics
from mmpc.nmpc.collision_rows import CM_PER_M, CollisionRows
from mmpc.nmpc.config import NmpcConfig

__all__ = ["NmpcOcp", "NP_REF", "NP_POSTURE", "ldl_pivots", "StageFunctions"]

NP_REF = 12  # parameters of the reference of one stage: p_ref (3), f(R_ref) (9); N+1 of them
NP_POSTURE = 9  # the posture term's: q_ref (7), w_q, the pose terms' scale s_pose
_INF = np.inf
_Sym = TypeVar("_Sym", ca.SX, ca.MX)   # the NLP is built in SX (IPOPT) or MX over compiled stage functions (RTI)


def ldl_pivots(A: Any) -> list[Any]:
    """Pivots d_i of A = L D L^T (no pivoting; A symmetric positive definite): det A = prod d_i.

    Written out for a symbolic 6x6 A this is ~5x smaller than casadi.det's expansion, and so
    are its derivatives (measured: 1.8k against 8.2k SX instructions for det and gradient).
    """
    n = A.shape[0]
    L: dict[tuple[int, int], Any] = {}      # entries of A's kind (SX, MX or numbers)
    d: list[Any] = []
    for j in range(n):
        dj = A[j, j] - sum(L[j, m] ** 2 * d[m] for m in range(j))
        d.append(dj)
        for i in range(j + 1, n):
            L[i, j] = (A[i, j] - sum(L[i, m] * L[j, m] * d[m] for m in range(j))) / dj
    return d


@dataclass(frozen=True)
class StageFunctions:
    """The model pieces the constraints are built from (SX casadi.Functions, or compiled externals)."""
    dynamics: ca.Function        # (x, u, tau_s) -> x_next, eq. (11) (explicit Euler)
    singularity: ca.Function     # q -> c(q): det(J J^T) or log det(J J^T), eq. (15e) corrected
    collision_self: ca.Function | None = None   # (q, S_self) -> selected self rows (cm), collision_rows
    collision_world: ca.Function | None = None  # (x, P) -> the broad phase's obstacle rows (cm)

    def functions(self) -> list[ca.Function]:
        return [f for f in (self.dynamics, self.singularity, self.collision_self, self.collision_world) if f is not None]

    def collision_functions(self) -> tuple[ca.Function, ca.Function]:
        """(collision_self, collision_world), which an OCP with collision rows needs."""
        assert self.collision_self is not None and self.collision_world is not None, "collision rows without functions"
        return self.collision_self, self.collision_world


class NmpcOcp:
    """The NLP of eq. (15) for one robot and config: layout, bounds, objective, constraints."""

    def __init__(self, robot: RobotModel, config: NmpcConfig):
        self.robot, self.config = robot, config
        self.N = N = config.horizon
        self.soft = bool(config.soft_constraints)
        self.kin = SymbolicKinematics(robot)
        self.model = PredictionModel(self.kin)
        self.H = np.asarray(robot.H, float)                       # eq. (2), 4x3
        self.omega_max_rad_s = float(robot.omega_max_rad_s)
        self.qdot_max_rad_s = np.asarray(robot.qdot_max_rad_s, float)
        margin_q = config.joint_limit_margin_rad                  # (15c) Q backed off from the stops
        self.q_lower = np.asarray(robot.q_lower, float) + margin_q
        self.q_upper = np.asarray(robot.q_upper, float) - margin_q
        self.box_lower_m, self.box_upper_m = config.ee_box_backed_off_m        # (15c), backed off
        eps = config.singularity_threshold          # (15e) with its margin: factor * eps
        self.c_min = float(np.log(eps)) if config.singularity_form == "log_det" else eps
        eps_check = config.singularity_check_factor * config.eps_manipulability   # the controller's checks
        self.c_check = float(np.log(eps_check)) if config.singularity_form == "log_det" else eps_check
        # (15e) rows in the QP: log det as it is (nepers), det in units of eps when soft
        self.sing_scale = 1.0 if (config.singularity_form == "log_det" or not self.soft) else 1.0 / config.eps_manipulability
        self.collision: CollisionRows | None = None
        if config.collision_avoidance:
            self.collision = CollisionRows(collision_model(robot.variant), self.kin, config.collision_margin_m,
                                           config.collision_self_margin_m,
                                           config.collision_rows_self, config.collision_rows_world,
                                           config.collision_rows_footprint)
        self.np_ref = NP_REF * (N + 1)                 # the references of stages 0..N
        self.posture = bool(config.posture_term)
        self.np_cost = self.np_ref + (NP_POSTURE if self.posture else 0)   # what the objective depends on
        self.np = self.np_cost + (self.collision.n_params if self.collision is not None else 0)
        # slacks per stage: one per (row kind, point of the period)
        M, Mc = config.singularity_substeps, config.collision_substeps
        keys: list[tuple[str, int]] = []
        if self.soft:
            keys += [("box", 0)] + [("singularity", j) for j in range(1, M + 1)]
            if self.collision is not None:
                keys += [("collision", j) for j in range(1, Mc + 1)]
        self.slack_keys = keys
        self.NS = len(keys)
        self.block = NX + NU + self.NS
        self.nw = N * self.block + NX
        self.sx = self._stage_functions_sx()
        self.lbw, self.ubw = self._variable_bounds()
        # the layout of g, as constraints() emits it (a symbolic pass, no solver built)
        _, _, _, layout = self._emit_constraints(ca.SX.sym("w", self.nw), ca.SX.sym("p", self.np), self.sx)
        self.layout = layout
        self.ng_stage = layout.ng_stage                    # path constraints per stage (for hpipm)
        self.singularity_rows = layout.rows("singularity")  # (15e), at the stages and between them
        # rows of g of the singularity constraint strictly between x_0 and x_1: their lower bound is
        # set per solve (the controller: not below the measured state's value, if under c_min)
        self.first_substep_rows = layout.rows("singularity", stage=0, before_end=True)

    # ------------------------------------------------------------------ layout
    def x_slice(self, k: int) -> slice:
        return slice(k * self.block, k * self.block + NX)

    def u_slice(self, k: int) -> slice:
        return slice(k * self.block + NX, k * self.block + NX + NU)

    def s_slice(self, k: int) -> slice:
        return slice(k * self.block + NX + NU, (k + 1) * self.block)

    def slack_index(self, kind: str, point: int) -> int:
        return self.slack_keys.index((kind, point))

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States (N+1, 20) and controls (N, 10) of a numeric w (views, no copy)."""
        w = np.asarray(w, float)
        blocks = w[: self.N * self.block].reshape(self.N, self.block)
        X = np.vstack([blocks[:, :NX], w[self.N * self.block:][None, :]])
        return X, blocks[:, NX:NX + NU]

    def slacks(self, w: np.ndarray) -> np.ndarray:
        """(N, NS) the slacks of a numeric w."""
        return np.asarray(w, float)[: self.N * self.block].reshape(self.N, self.block)[:, NX + NU:]

    def pack(self, X: np.ndarray, U: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The inverse of :meth:`unpack` (into ``out`` if given); slacks zero."""
        w = np.empty(self.nw) if out is None else out
        blocks = w[: self.N * self.block].reshape(self.N, self.block)
        blocks[:, :NX] = X[: self.N]
        blocks[:, NX:NX + NU] = U
        blocks[:, NX + NU:] = 0.0
        w[self.N * self.block:] = X[self.N]
        return w

    def parameters(self, p_ref: np.ndarray, R_ref: np.ndarray, collision_params: np.ndarray | None = None,
                   posture: tuple[np.ndarray, float, float] | None = None) -> np.ndarray:
        """p = [r_0, ..., r_N, q_ref, w_q, the collision rows' parameters], r_k = [p_ref,k, f(R_ref,k)]
        (eq. 4: the columns stacked). ``p_ref`` (3,) and ``R_ref`` (3, 3) are a set point (the same at
        every stage), (N+1, 3) and (N+1, 3, 3) one pose a stage. ``posture``: (q_ref (7) rad, w_q, s_pose),
        None: the term off (w_q = 0, s_pose = 1). Collision parameters: ``CollisionRows.select``'s (the broad phase's
        choice); if None, the first self rows, no obstacle."""
        n = self.N + 1
        P = np.broadcast_to(np.asarray(p_ref, float).reshape(-1, 3), (n, 3))
        R = np.broadcast_to(np.asarray(R_ref, float).reshape(-1, 3, 3), (n, 3, 3))
        ref = np.concatenate([P, R.transpose(0, 2, 1).reshape(n, 9)], axis=1).reshape(-1)  # row k: [p_k, f(R_k)]
        if self.posture:
            q_ref, w_q, s_pose = (np.zeros(7), 0.0, 1.0) if posture is None else posture
            ref = np.concatenate([ref, np.asarray(q_ref, float).reshape(7), [float(w_q), float(s_pose)]])
        elif posture is not None and (float(posture[1]) != 0.0 or float(posture[2]) != 1.0):
            raise ConfigError("NmpcOcp.parameters: a posture weight needs NmpcConfig 'posture_term': true")
        col = self.collision
        if col is None:
            return ref
        if collision_params is None:
            collision_params = np.zeros(col.n_params)
            collision_params[: col.k_self * col.n_self] = np.eye(col.k_self, col.n_self).reshape(-1, order="F")
        return np.concatenate([ref, np.asarray(collision_params, float)])

    # ------------------------------------------------------------------ model pieces
    def _stage_functions_sx(self) -> StageFunctions:
        x, u, tau = ca.SX.sym("x", NX), ca.SX.sym("u", NU), ca.SX.sym("tau_s")
        dynamics = ca.Function("mmpc_dyn", [x, u, tau], [self.model.f_mm_fn(x, u, tau)], ["x", "u", "tau_s"], ["x_next"])
        q = ca.SX.sym("q", 7)
        J = self.kin.jacobian_base_fn(q)                                  # 6x7 geometric Jacobian
        d = ldl_pivots(ca.mtimes(J, J.T))
        if self.config.singularity_form == "log_det":
            c = sum(ca.log(di) for di in d)                               # log det(J J^T)
        else:
            c = d[0] * d[1] * d[2] * d[3] * d[4] * d[5]                   # det(J J^T)
        singularity = ca.Function("mmpc_sing", [q], [c], ["q"], ["c"])
        if self.collision is None:
            return StageFunctions(dynamics, singularity)
        return StageFunctions(dynamics, singularity, self.collision.self_sel_fn, self.collision.world_sel_fn)

    # ------------------------------------------------------------------ the problem
    def objective(self, w, p):
        """J of eq. (13), with E^theta of eq. (14), + the slacks' exact penalty. Affine residuals and a
        quadratic penalty: the Hessian is Gauss-Newton exactly."""
        cfg, N = self.config, self.N
        Qp, Qth, Sp, Sth, R = (ca.DM(d) for d in (cfg.Q_p_diag, cfg.Q_theta_diag, cfg.S_p_diag,
                                                   cfg.S_theta_diag, cfg.R_diag))
        f_I = ca.vec(ca.DM.eye(3))

        def errors(x, k):                                                    # against stage k's reference
            p_ref, R_ref = p[NP_REF * k:NP_REF * k + 3], ca.reshape(p[NP_REF * k + 3:NP_REF * (k + 1)], 3, 3)
            s = PredictionState.unpack(x)
            e_p = s.p_world_ee - p_ref                                       # E^p = p - p_r
            e_th = f_I - ca.vec(ca.mtimes(s.R_world_ee.T, R_ref))            # (15) E^theta = f(I) - f(R^T R_r)
            return e_p, e_th

        J = 0
        rho = ca.DM(self.slack_penalties) if self.NS else None
        # the posture term's parameters: target, weight and the pose terms' scale (1: the paper's cost)
        q_ref, w_q, s_pose = (p[self.np_ref:self.np_ref + 7], p[self.np_ref + 7], p[self.np_ref + 8]) if self.posture \
            else (None, None, 1.0)
        for k in range(N):                                                   # stages k .. k+N-1
            e_p, e_th = errors(w[self.x_slice(k)], k)
            u = w[self.u_slice(k)]
            J += s_pose * (ca.dot(Qp * e_p, e_p) + ca.dot(Qth * e_th, e_th)) + ca.dot(R * u, u)
            if self.NS:
                s = w[self.s_slice(k)]
                J += ca.dot(rho, s) + 0.5 * cfg.slack_hessian * ca.dot(s, s)   # exact penalty rho |s|_1, s >= 0
        e_p, e_th = errors(w[self.x_slice(N)], N)
        J += s_pose * (ca.dot(Sp * e_p, e_p) + ca.dot(Sth * e_th, e_th))    # J_f, the terminal cost
        if self.posture:                # w_q |q_k - q_ref|^2 over stages 1..N (x_0 is measured): the posture term
            for k in range(1, N + 1):
                e_q = w[self.x_slice(k)][XI.q] - q_ref
                J += w_q * ca.dot(e_q, e_q)
        return J

    @property
    def slack_penalties(self) -> np.ndarray:
        cfg = self.config
        rho = {"box": cfg.penalty_box, "singularity": cfg.penalty_singularity, "collision": cfg.penalty_collision}
        return np.array([rho[kind] for kind, _ in self.slack_keys], float)

    def constraints(self, w: _Sym, p: _Sym, fns: StageFunctions) -> tuple[_Sym, np.ndarray, np.ndarray]:
        """g(w; p) with its bounds, in stage order [defect_0, path_0, defect_1, path_1, ..., path_N]."""
        g, lbg, ubg, _ = self._emit_constraints(w, p, fns)
        return g, lbg, ubg

    def _emit_constraints(self, w, p, fns: StageFunctions):
        N, tau, cfg = self.N, self.config.tau_s, self.config
        stages = _StageRows(N)
        X = [w[self.x_slice(k)] for k in range(N + 1)]
        U = [w[self.u_slice(k)] for k in range(N)]
        S = [w[self.s_slice(k)] for k in range(N)]
        col = self.collision
        if col is not None:
            collision_self, collision_world = fns.collision_functions()
            n_s = col.k_self * col.n_self
            S_self, P_world = p[self.np_cost:self.np_cost + n_s], p[self.np_cost + n_s:]
        M, Mc = cfg.singularity_substeps, cfg.collision_substeps
        # --- dynamics (15b): multiple shooting, x_{k+1} = f_mm(x_k, u_k), eq. (11)
        for k in range(N):
            stages.defect(k, fns.dynamics(X[k], U[k], tau) - X[k + 1])
        # --- path constraints on the controls (15d): U_mr, |H u|_inf <= omega_max (eq. 2), hard
        for k in range(N):
            stages.path(k, ca.mtimes(ca.DM(self.H), U[k][UI.u]), -self.omega_max_rad_s, self.omega_max_rad_s)
        if self.soft:
            lo, hi = self.box_lower_m, self.box_upper_m
            for k in range(N):
                q_at = lambda a: X[k][XI.q] + (a * tau) * U[k][UI.qdot]  # noqa: E731 - the joints move on straight lines
                x_end = fns.dynamics(X[k], U[k], tau)                          # = x_{k+1} (hard defect)
                s = lambda kind, j: S[k][self.slack_index(kind, j)]  # noqa: E731 - period k's slacks
                # (15e) at M points of period k, the last one x_{k+1}: log det in nepers or det / eps
                for j in range(1, M + 1):
                    stages.path(k, self.sing_scale * fns.singularity(q_at(j / M)) + s("singularity", j),
                                self.sing_scale * self.c_min, _INF, kind="singularity", point=j, end=(j == M))
                # (15c) the backed-off ee box's floor and ceiling at x_{k+1}, in cm (one slack for both;
                # its x, y faces at +-3 m stay bounds on x_{k+1}: no start or plan comes near them)
                z_end = x_end[2]
                stages.path(k, CM_PER_M * ca.vertcat(z_end - lo[2], hi[2] - z_end) + s("box", 0), 0.0, _INF,
                            kind="box", point=1, end=True)
                if col is not None:
                    for j in range(1, Mc + 1):                                 # body, floor, self, in cm
                        stages.path(k, collision_self(q_at(j / Mc), S_self) + s("collision", j), 0.0, _INF,
                                    kind="collision", point=j, end=(j == Mc))
                    stages.path(k, collision_world(x_end, P_world) + s("collision", Mc), 0.0, _INF,  # obstacles
                                kind="obstacle", point=Mc, end=True)
        else:
            # --- singularity (15e) between the stages: the joints move on straight lines in a period
            for k in range(N):
                for j in range(1, M):
                    stages.path(k, fns.singularity(X[k][XI.q] + (j * tau / M) * U[k][UI.qdot]), self.c_min, _INF,
                                kind="singularity", point=j)
                if col is not None:
                    for j in range(1, Mc):
                        stages.path(k, collision_self(X[k][XI.q] + (j * tau / Mc) * U[k][UI.qdot], S_self), 0.0, _INF,
                                    kind="collision", point=j)
            # --- singularity (15e), corrected: det(J J^T) >= factor * eps on the predicted stages
            for k in range(1, N + 1):
                stages.path(k, fns.singularity(X[k][XI.q]), self.c_min, _INF, kind="singularity", point=0, end=True)
                if col is not None:
                    stages.path(k, collision_self(X[k][XI.q], S_self), 0.0, _INF, kind="collision", point=0, end=True)
                    stages.path(k, collision_world(X[k], P_world), 0.0, _INF, kind="obstacle", point=0, end=True)
        return stages.emit()

    def _variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """lbw, ubw: (15d) joint speeds, (15c) joint limits Q (and the ee box when hard), s >= 0;
        x_0 is set per solve."""
        lbw, ubw = np.full(self.nw, -_INF), np.full(self.nw, _INF)
        for k in range(self.N):
            u = self.u_slice(k)
            lbw[u][UI.qdot], ubw[u][UI.qdot] = -self.qdot_max_rad_s, self.qdot_max_rad_s   # (15d) |qdot|_inf <= qdot_max
            lbw[self.s_slice(k)] = 0.0                                               # slacks
        for k in range(1, self.N + 1):
            x = self.x_slice(k)
            lbw[x][XI.q], ubw[x][XI.q] = self.q_lower, self.q_upper               # (15c) q in Q, hard
            n_box = 2 if self.soft else 3                                            # soft: z by rows
            lbw[x][0:n_box], ubw[x][0:n_box] = self.box_lower_m[0:n_box], self.box_upper_m[0:n_box]  # (15c) ee box
        return lbw, ubw

    def set_initial_state(self, lbw: np.ndarray, ubw: np.ndarray, x_hat: np.ndarray) -> None:
        """Boundary condition x_0 = x_hat (the measured state), written into the bound arrays."""
        lbw[self.x_slice(0)] = x_hat
        ubw[self.x_slice(0)] = x_hat

    # ------------------------------------------------------------------ the NLP in SX (IPOPT, tests)
    def nlp_sx(self) -> dict:
        w, p = ca.SX.sym("w", self.nw), ca.SX.sym("p", self.np)
        g, lbg, ubg = self.constraints(w, p, self.sx)
        return {"x": w, "p": p, "f": self.objective(w, p), "g": g, "lbg": lbg, "ubg": ubg}


class _StageRows:
    """Collects constraint rows per stage and emits them in the order hpipm needs."""

    def __init__(self, N: int):
        self.N = N
        self._defects: list = [None] * N
        self._paths: list[list] = [[] for _ in range(N + 1)]

    def defect(self, k: int, expr) -> None:
        self._defects[k] = expr

    def path(self, k: int, expr, lb, ub, kind: str = "path", point: int = 0, end: bool = False) -> None:
        n = expr.shape[0]
        self._paths[k].append((expr, np.broadcast_to(np.asarray(lb, float), (n,)), np.broadcast_to(np.asarray(ub, float), (n,)),
                               kind, point, end))

    def emit(self):
        """(g, lbg, ubg, layout)."""
        rows, lbs, ubs, kinds, stages, points, ends = [], [], [], [], [], [], []
        for k in range(self.N + 1):
            if k < self.N:
                d = self._defects[k]
                rows.append(d)
                lbs.append(np.zeros(d.shape[0]))
                ubs.append(np.zeros(d.shape[0]))
                kinds += ["defect"] * d.shape[0]
                stages += [k] * d.shape[0]
                points += [0] * d.shape[0]
                ends += [False] * d.shape[0]
            for expr, lb, ub, kind, point, end in self._paths[k]:
                rows.append(expr)
                lbs.append(lb)
                ubs.append(ub)
                n = expr.shape[0]
                kinds += [kind] * n
                stages += [k] * n
                points += [point] * n
                ends += [end] * n
        layout = _Layout(np.array(kinds), np.array(stages), np.array(points), np.array(ends, bool), self.N)
        return ca.vertcat(*rows), np.concatenate(lbs), np.concatenate(ubs), layout


@dataclass(frozen=True)
class _Layout:
    """What each row of g is: its kind ("defect", "path", "singularity", "box", "collision",
    "obstacle"), its stage, its point in the period and whether it is the period's end point."""

    kinds: np.ndarray
    stages: np.ndarray
    points: np.ndarray
    ends: np.ndarray
    N: int

    def rows(self, kind: str, stage: int | None = None, before_end: bool = False) -> np.ndarray:
        mask = self.kinds == kind
        if stage is not None:
            mask &= self.stages == stage
        if before_end:
            mask &= ~self.ends
        return np.flatnonzero(mask)

    @property
    def ng_stage(self) -> list[int]:
        """Path constraints (all but the defects) per stage 0..N."""
        paths = self.kinds != "defect"
        return [int(np.sum(paths & (self.stages == k))) for k in range(self.N + 1)]
