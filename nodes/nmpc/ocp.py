"""The optimal control problem of eq. (15), transcribed by multiple shooting into one NLP.

    minimise    f(w; p)                      objective (13) with the orientation error (14)
    over        w = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N]
    subject to  lbg <= g(w) <= ubg           dynamics (15b), wheel speeds (15d), singularity (15e)
                lbw <= w <= ubw              joint speeds (15d), joint limits and ee box (15c),
                                             and the boundary condition x_0 = x_hat

x is the prediction state of eq. (11) (``mmpc.model.prediction``: p_world_ee, theta =
f(R_world_ee), q, base yaw; 20 numbers), u the control (base twist, joint speeds; 10).
The parameter p = [p_ref (3), f(R_ref) (9)] is the reference, set before each solve; the
measured state x_hat enters through the bounds of x_0.

One definition feeds both backends: :meth:`NmpcOcp.constraints` takes the stage functions as
arguments, so IPOPT gets it in SX with the symbolic model and the real-time iteration gets
it in MX with the same functions compiled to C; ``tests/test_nmpc_ocp.py`` checks that both
give the same g and Jacobian. The constraint order is the one structure-exploiting QP
solvers need (per stage: the dynamics defect, then that stage's path constraints).

Departures from the paper, all in robot.md or the README:
- (15e) uses the 6x7 geometric Jacobian J (J_a J_a^T of the paper is singular), and it is
  imposed on the predicted stages k = 1..N only: x_0 is measured, not decided, and the
  start of every scenario sits just above any useful threshold (det ~ 4.7e-6); and with a
  margin, det >= ``singularity_margin_factor`` * eps (the plant's monitor keeps eps); and
  between the stages too, at ``singularity_substeps`` points of each period.
- (15c) the ee box is imposed on the predicted stages, backed off by ``ee_box_margin_m``
  (the Euler model's worst one-step error) and its floor by ``ee_box_floor_margin_m`` more
  (the drives' lag braking against gravity), so the plant stays inside the real box.
- the base yaw is a 20th state (robot.md item 5), unconstrained.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np

from mmpc.model.prediction import NU, NX, PredictionModel, PredictionState
from mmpc.model.robot import RobotModel
from mmpc.model.symbolic import SymbolicKinematics
from mmpc.nmpc.config import NmpcConfig

__all__ = ["NmpcOcp", "NP", "ldl_pivots"]

NP = 12  # parameters: p_ref (3), f(R_ref) (9)
_INF = np.inf


def ldl_pivots(A) -> list:
    """Pivots d_i of A = L D L^T (no pivoting; A symmetric positive definite): det A = prod d_i.

    Written out for a symbolic 6x6 A this is ~5x smaller than casadi.det's expansion, and so
    are its derivatives (measured: 1.8k against 8.2k SX instructions for det and gradient).
    """
    n = A.shape[0]
    L: dict[tuple[int, int], object] = {}
    d: list = []
    for j in range(n):
        dj = A[j, j] - sum(L[j, m] ** 2 * d[m] for m in range(j))
        d.append(dj)
        for i in range(j + 1, n):
            L[i, j] = (A[i, j] - sum(L[i, m] * L[j, m] * d[m] for m in range(j))) / dj
    return d


@dataclass(frozen=True)
class StageFunctions:
    """The model pieces the constraints are built from (SX casadi.Functions, or compiled externals)."""
    dynamics: Callable        # (x, u, tau_s) -> x_next, eq. (11) (explicit Euler)
    singularity: Callable     # q -> c(q): det(J J^T) or log det(J J^T), eq. (15e) corrected


class NmpcOcp:
    """The NLP of eq. (15) for one robot and config: layout, bounds, objective, constraints."""

    def __init__(self, robot: RobotModel, config: NmpcConfig):
        self.robot, self.config = robot, config
        self.N = N = config.horizon
        self.nw = N * (NX + NU) + NX
        self.kin = SymbolicKinematics(robot)
        self.model = PredictionModel(self.kin)
        self.H = np.asarray(robot.H, float)                       # eq. (2), 4x3
        self.omega_max_rad_s = float(robot.omega_max_rad_s)
        self.qdot_max_rad_s = np.asarray(robot.qdot_max_rad_s, float)
        self.q_lower, self.q_upper = np.asarray(robot.q_lower, float), np.asarray(robot.q_upper, float)
        self.box_lower_m, self.box_upper_m = config.ee_box_backed_off_m        # (15c), backed off
        eps = config.singularity_threshold          # (15e) with its margin: factor * eps
        self.c_min = float(np.log(eps)) if config.singularity_form == "log_det" else eps
        self.sx = self._stage_functions_sx()
        self.lbw, self.ubw = self._variable_bounds()
        # the layout of g, as constraints() emits it (a symbolic pass, no solver built)
        _, _, _, layout = self._emit_constraints(ca.SX.sym("w", self.nw), self.sx)
        self.ng_stage = layout.ng_stage                    # path constraints per stage (for hpipm)
        self.singularity_rows = layout.rows("singularity")  # (15e), at the stages and between them
        # rows of g of the singularity constraint between x_0 and x_1: their lower bound is set per
        # solve (the controller: not below the measured state's value, if that is under c_min)
        self.first_substep_rows = layout.rows("singularity", stage=0)

    # ------------------------------------------------------------------ layout
    def x_slice(self, k: int) -> slice:
        return slice(k * (NX + NU), k * (NX + NU) + NX)

    def u_slice(self, k: int) -> slice:
        return slice(k * (NX + NU) + NX, (k + 1) * (NX + NU))

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States (N+1, 20) and controls (N, 10) of a numeric w (views, no copy)."""
        w = np.asarray(w, float)
        blocks = w[: self.N * (NX + NU)].reshape(self.N, NX + NU)
        X = np.vstack([blocks[:, :NX], w[self.N * (NX + NU):][None, :]])
        return X, blocks[:, NX:]

    def pack(self, X: np.ndarray, U: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The inverse of :meth:`unpack` (into ``out`` if given)."""
        w = np.empty(self.nw) if out is None else out
        blocks = w[: self.N * (NX + NU)].reshape(self.N, NX + NU)
        blocks[:, :NX] = X[: self.N]
        blocks[:, NX:] = U
        w[self.N * (NX + NU):] = X[self.N]
        return w

    @staticmethod
    def parameters(p_ref: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
        """p = [p_ref, f(R_ref)] (eq. 4: the columns of R_ref stacked)."""
        return np.concatenate([np.asarray(p_ref, float).reshape(3), np.asarray(R_ref, float).reshape(9, order="F")])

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
        return StageFunctions(dynamics, singularity)

    # ------------------------------------------------------------------ the problem
    def objective(self, w, p):
        """J of eq. (13), with E^theta of eq. (14). Affine residuals: the Hessian is Gauss-Newton exactly."""
        cfg, N = self.config, self.N
        p_ref, R_ref = p[0:3], ca.reshape(p[3:12], 3, 3)
        Qp, Qth, Sp, Sth, R = (ca.DM(d) for d in (cfg.Q_p_diag, cfg.Q_theta_diag, cfg.S_p_diag,
                                                   cfg.S_theta_diag, cfg.R_diag))
        f_I = ca.vec(ca.DM.eye(3))

        def errors(x):
            s = PredictionState.unpack(x)
            e_p = s.p_world_ee - p_ref                                       # E^p = p - p_r
            e_th = f_I - ca.vec(ca.mtimes(s.R_world_ee.T, R_ref))            # (15) E^theta = f(I) - f(R^T R_r)
            return e_p, e_th

        J = 0
        for k in range(N):                                                   # stages k .. k+N-1
            e_p, e_th = errors(w[self.x_slice(k)])
            u = w[self.u_slice(k)]
            J += ca.dot(Qp * e_p, e_p) + ca.dot(Qth * e_th, e_th) + ca.dot(R * u, u)
        e_p, e_th = errors(w[self.x_slice(N)])
        J += ca.dot(Sp * e_p, e_p) + ca.dot(Sth * e_th, e_th)               # J_f, the terminal cost
        return J

    def constraints(self, w, fns: StageFunctions) -> tuple[object, np.ndarray, np.ndarray]:
        """g(w) with its bounds, in stage order [defect_0, path_0, defect_1, path_1, ..., path_N]."""
        g, lbg, ubg, _ = self._emit_constraints(w, fns)
        return g, lbg, ubg

    def _emit_constraints(self, w, fns: StageFunctions):
        N, tau = self.N, self.config.tau_s
        stages = _StageRows(N)
        X = [w[self.x_slice(k)] for k in range(N + 1)]
        U = [w[self.u_slice(k)] for k in range(N)]
        # --- dynamics (15b): multiple shooting, x_{k+1} = f_mm(x_k, u_k), eq. (11)
        for k in range(N):
            stages.defect(k, fns.dynamics(X[k], U[k], tau) - X[k + 1])
        # --- path constraints on the controls (15d): U_mr, |H u|_inf <= omega_max (eq. 2)
        for k in range(N):
            stages.path(k, ca.mtimes(ca.DM(self.H), U[k][0:3]), -self.omega_max_rad_s, self.omega_max_rad_s)
        # --- singularity (15e) between the stages: the joints move on straight lines in a period
        M = self.config.singularity_substeps
        for k in range(N):
            for j in range(1, M):
                stages.path(k, fns.singularity(X[k][12:19] + (j * tau / M) * U[k][3:10]), self.c_min, _INF,
                            kind="singularity")
        # --- singularity (15e), corrected: det(J J^T) >= factor * eps on the predicted stages
        for k in range(1, N + 1):
            stages.path(k, fns.singularity(X[k][12:19]), self.c_min, _INF, kind="singularity")
        return stages.emit()

    def _variable_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """lbw, ubw: (15d) joint speeds, (15c) joint limits Q and the ee box; x_0 is set per solve."""
        lbw, ubw = np.full(self.nw, -_INF), np.full(self.nw, _INF)
        for k in range(self.N):
            u = self.u_slice(k)
            lbw[u][3:10], ubw[u][3:10] = -self.qdot_max_rad_s, self.qdot_max_rad_s   # (15d) |qdot|_inf <= qdot_max
        for k in range(1, self.N + 1):
            x = self.x_slice(k)
            lbw[x][12:19], ubw[x][12:19] = self.q_lower, self.q_upper               # (15c) q in Q
            lbw[x][0:3], ubw[x][0:3] = self.box_lower_m, self.box_upper_m           # (15c) ee box, backed off
        return lbw, ubw

    def set_initial_state(self, lbw: np.ndarray, ubw: np.ndarray, x_hat: np.ndarray) -> None:
        """Boundary condition x_0 = x_hat (the measured state), written into the bound arrays."""
        lbw[self.x_slice(0)] = x_hat
        ubw[self.x_slice(0)] = x_hat

    # ------------------------------------------------------------------ the NLP in SX (IPOPT, tests)
    def nlp_sx(self) -> dict:
        w, p = ca.SX.sym("w", self.nw), ca.SX.sym("p", NP)
        g, lbg, ubg = self.constraints(w, self.sx)
        return {"x": w, "p": p, "f": self.objective(w, p), "g": g, "lbg": lbg, "ubg": ubg}


class _StageRows:
    """Collects constraint rows per stage and emits them in the order hpipm needs."""

    def __init__(self, N: int):
        self.N = N
        self._defects: list = [None] * N
        self._paths: list[list] = [[] for _ in range(N + 1)]

    def defect(self, k: int, expr) -> None:
        self._defects[k] = expr

    def path(self, k: int, expr, lb, ub, kind: str = "path") -> None:
        n = expr.shape[0]
        self._paths[k].append((expr, np.broadcast_to(np.asarray(lb, float), (n,)), np.broadcast_to(np.asarray(ub, float), (n,)),
                               kind))

    def emit(self):
        """(g, lbg, ubg, layout)."""
        rows, lbs, ubs, kinds, stages = [], [], [], [], []
        for k in range(self.N + 1):
            if k < self.N:
                d = self._defects[k]
                rows.append(d)
                lbs.append(np.zeros(d.shape[0]))
                ubs.append(np.zeros(d.shape[0]))
                kinds += ["defect"] * d.shape[0]
                stages += [k] * d.shape[0]
            for expr, lb, ub, kind in self._paths[k]:
                rows.append(expr)
                lbs.append(lb)
                ubs.append(ub)
                kinds += [kind] * expr.shape[0]
                stages += [k] * expr.shape[0]
        return ca.vertcat(*rows), np.concatenate(lbs), np.concatenate(ubs), _Layout(np.array(kinds), np.array(stages))


@dataclass(frozen=True)
class _Layout:
    """What each row of g is: its kind ("defect", "path", "singularity") and its stage."""

    kinds: np.ndarray
    stages: np.ndarray

    def rows(self, kind: str, stage: int | None = None) -> np.ndarray:
        mask = self.kinds == kind
        return np.flatnonzero(mask if stage is None else mask & (self.stages == stage))

    @property
    def ng_stage(self) -> list[int]:
        """Path constraints (all but the defects) per stage 0..N."""
        paths = self.kinds != "defect"
        return [int(np.sum(paths & (self.stages == k))) for k in range(int(self.stages.max()) + 1)]
