"""The two ways of solving the NLP of :mod:`mmpc.nmpc.ocp`, behind one small interface.

``IpoptBackend`` is the paper's: the whole NLP in CasADi SX, IPOPT with MUMPS and the exact
Hessian of the Lagrangian, warm started from the shifted previous solution (primal).

``RtiBackend`` is a Gauss-Newton SQP in the real-time iteration form (Diehl et al. 2005):
each iteration linearises the constraints at the current iterate and solves one convex QP
with HPIPM (Riccati-based, it uses the stage structure of multiple shooting). The objective
(13) is a sum of squares of residuals affine in w, so its Hessian, the Gauss-Newton matrix,
is constant for a given reference; the second derivatives of the dynamics and of
det(J J^T), where most of an exact-Hessian solve goes, are never formed. The stage functions
(the model of eq. 11 and the singularity function) are compiled to C once (cached on disk)
and called from a CasADi MX function that assembles g and its Jacobian: one call for the
linearisation, one for the QP. ``rti_iterations = 1`` is the real-time iteration; more
iterations (until the step is below ``rti_step_tol``) converge, from a warm start, to the same
KKT point as IPOPT (from a cold start far from the goal the full-step Gauss-Newton iterates
can cycle: see the README).

Both return a :class:`SolveOutcome`; neither raises on a failed solve.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import casadi as ca
import numpy as np

from mmpc.errors import SolverError
from mmpc.nmpc.codegen import CompileInfo, compile_functions
from mmpc.nmpc.config import NmpcConfig
from mmpc.nmpc.ocp import NmpcOcp, StageFunctions

__all__ = ["Status", "SolveOutcome", "RtiBackend", "IpoptBackend", "make_backend", "PROFILE_KEYS"]

#: The parts of one RTI solve that ``RtiBackend.profile`` times (CPU s; qp_iterations: HPIPM's, summed):
#: the linearisation (g and its Jacobian), the QP call (CasADi's interface and HPIPM), of which
#: HPIPM's own solver time, and the line search's trial points.
PROFILE_KEYS = ("linearisation_s", "qp_s", "hpipm_s", "line_search_s", "qp_iterations")

#: HPIPM bounds every variable (CasADi's interface); an infinite bound is replaced by this. With
#: CasADi's default, 1e8, HPIPM cannot bring its complementarity gap below ~1e-9 (measured: it
#: stops at its iteration limit at the optimum); no QP step comes anywhere near 1e4.
QP_INF = 1e4


class Status(IntEnum):
    """Solve status (``NmpcResult.status``): 0 is success, the rest say why a fallback was used."""
    SOLVED = 0             # converged (ipopt), or the real-time iteration's QP(s) solved
    NOT_CONVERGED = 1      # iteration limit without convergence (ipopt)
    TIME_BUDGET = 2        # the solve took longer than time_budget_s
    SOLVER_FAILED = 3      # QP / NLP failure (infeasible, step failure, ...)
    NON_FINITE = 4         # NaN or inf in the solution
    OUTSIDE_U = 5          # the solver's command is outside U beyond the tolerance
    BAD_INPUT = 6          # the measured state or the reference is not finite / wrong size
    EXCEPTION = 7          # anything else (caught, never raised in the loop)
    SINGULAR_STEP = 8      # the command would take the arm below the singularity threshold (15e)
    COLLISION_STEP = 9     # the command would make a contact (covering spheres) at the next instant


@dataclass
class SolveOutcome:
    w: np.ndarray           # the solution (or last iterate)
    lam_g: np.ndarray
    lam_w: np.ndarray
    status: Status
    status_text: str
    iterations: int
    cost: float
    converged: bool         # a KKT point to the backend's tolerance (RTI: step below rti_step_tol)


class RtiBackend:
    """Gauss-Newton SQP / real-time iteration on HPIPM with compiled stage functions."""

    name = "rti"

    def __init__(self, ocp: NmpcOcp, config: NmpcConfig):
        self.ocp, self.config = ocp, config
        t0 = time.perf_counter()
        if config.codegen:
            ext, self.compile_info = compile_functions("mmpc_stage", ocp.sx.functions(), config.codegen_opt_level)
            sx = ocp.sx
            fns = StageFunctions(ext["mmpc_dyn"], ext["mmpc_sing"],
                                 ext["mmpc_coll_self_sel"] if sx.collision_self is not None else None,
                                 ext["mmpc_coll_world_sel"] if sx.collision_world is not None else None)
        else:
            fns, self.compile_info = ocp.sx, CompileInfo(None, False, 0.0, 0)
        # linearisation of the constraints: g(w; p) and dg/dw in one call (MX over the stage functions)
        w, pm = ca.MX.sym("w", ocp.nw), ca.MX.sym("p", ocp.np)
        g, self.lbg, self.ubg = ocp.constraints(w, pm, fns)
        self._lin = ca.Function("rti_lin", [w, pm], [g, ca.jacobian(g, w)], ["w", "p"], ["g", "jac_g"])
        self._g = ca.Function("rti_g", [w, pm], [g], ["w", "p"], ["g"])   # the line search's trial points
        # objective: value and gradient; its Hessian (Gauss-Newton, exact here) depends on p only
        ws, ps = ca.SX.sym("w", ocp.nw), ca.SX.sym("p", ocp.np)
        f = ocp.objective(ws, ps)
        hess_f, grad_f = ca.hessian(f, ws)
        if ca.depends_on(hess_f, ws):  # would mean a residual is not affine: then this is not Gauss-Newton
            raise SolverError("rti: the objective's Hessian depends on w; the Gauss-Newton form assumes affine residuals")
        self._cost = ca.Function("rti_cost", [ws, ps], [f, grad_f], ["w", "p"], ["f", "grad_f"])
        self._hess = ca.Function("rti_hess", [ps], [hess_f], ["p"], ["H"])
        # the QP's Hessian: H + lm I (Levenberg-Marquardt, rti_regularisation; lm = 0: H itself)
        lm = config.rti_regularisation
        hess_qp = hess_f + lm * ca.DM.eye(ocp.nw) if lm > 0 else hess_f
        self._hess_qp = ca.Function("rti_hess_qp", [ps], [hess_qp], ["p"], ["H"]) if lm > 0 else None
        # f is quadratic in w: f(w) = f0 + c^T w + w^T H w / 2, grad f = c + H w. H, c, f0 are
        # computed once per reference; each iteration then needs no call for the objective.
        self._quad_p: np.ndarray | None = None        # the reference H, c, f0 are for (None: none yet)
        self._H: ca.DM = ca.DM()                       # all set by _set_reference before a solve uses them
        self._c = self._H_vals = np.zeros(0)
        self._H_rows = self._H_cols = np.zeros(0, np.int64)
        self._f0 = 0.0
        jac_sp = self._lin.sparsity_out(1)
        self.profile: dict[str, float] = dict.fromkeys(PROFILE_KEYS, 0.0)   # the last solve's
        self._nu = 0.0                                                       # the merit's penalty weight
        #: if a list, each SQP iteration appends (its QP step dw, the rows' multipliers): `mmpc bench --cycles`
        self.trace: list[tuple[np.ndarray, np.ndarray]] | None = None
        self._qp = ca.conic("rti_qp", "hpipm", {"h": hess_qp.sparsity(), "a": jac_sp}, self._qp_options(ocp, config))
        # the stopping test looks at the step of the first rti_step_stages stages (all: None)
        n_test = config.rti_step_stages
        self._step_test_n = ocp.nw if n_test is None or n_test >= ocp.N else n_test * ocp.block
        self.build_time_s = time.perf_counter() - t0

    @staticmethod
    def _qp_options(ocp: NmpcOcp, config: NmpcConfig) -> dict:
        """HPIPM with the stage structure of multiple shooting. Mode speed_abs: an absolute test on
        the complementarity gap; the relative modes stall at the optimum here (measured on
        closed-loop QPs of scenario 8). (qrqp failed the first QP of scenario 2 at its iteration
        limit and OSQP ended "solved inaccurate": measured, not offered.)"""
        N = ocp.N
        return {"error_on_fail": False, "N": N, "nx": [20] * (N + 1), "nu": [ocp.block - 20] * N + [0], "ng": ocp.ng_stage,
                "inf": QP_INF, "hpipm": {"mode": "speed_abs", "iter_max": config.qp_max_iter, "res_m_max": config.qp_tol}}

    def solve(self, w0: np.ndarray, lam_g0: np.ndarray, lam_w0: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
              p: np.ndarray, time_budget_s: float | None, max_iterations: int | None = None) -> SolveOutcome:
        cfg = self.config
        t0 = time.perf_counter()
        if self._quad_p is None or not np.array_equal(self._quad_p, p[:self.ocp.np_cost]):
            self._set_reference(p)
        w, lam_g, lam_w = w0.copy(), lam_g0.copy(), lam_w0.copy()
        n_iter = max_iterations or cfg.rti_iterations
        status, text, converged, it = Status.SOLVED, "rti step", False, 0
        prof = self.profile = dict.fromkeys(PROFILE_KEYS, 0.0)   # CPU s of this solve, by part
        clock = time.process_time
        dw_prev: np.ndarray | None = None
        for it in range(1, n_iter + 1):
            c0 = clock()
            g, jac_g = self._lin(w, p)
            g = g.full().ravel()
            c1 = clock()
            r = self._qp(h=self._H_qp, g=self._c + self._H_times(w), a=jac_g, lba=self.lbg - g, uba=self.ubg - g,
                         lbx=lbw - w, ubx=ubw - w)
            stats = self._qp.stats()
            c2 = clock()
            prof["linearisation_s"] += c1 - c0
            prof["qp_s"] += c2 - c1
            prof["hpipm_s"] += float(stats.get("t_proc_solver", 0.0))
            prof["qp_iterations"] += float(stats.get("iter_count", 0))
            if not stats.get("success", False):
                text = f"qp failed (hpipm status {stats.get('return_status', '?')}) at iteration {it}"
                if it == 1 or not cfg.rti_keep_iterate:
                    status = Status.SOLVER_FAILED
                else:   # the iterate of the QPs that solved is kept, as when the iteration budget ends
                    text += f"; iterate {it - 1} kept"
                break
            dw = r["x"].full().ravel()
            if not np.all(np.isfinite(dw)):
                status, text = Status.NON_FINITE, f"non-finite QP step at iteration {it}"
                break
            lam_g = r["lam_a"].full().ravel()
            lam_w = r["lam_x"].full().ravel()
            if self.trace is not None:
                self.trace.append((dw, lam_g))
            c3 = clock()
            alpha = self._line_search(w, dw, g, lam_g, p) if cfg.rti_line_search else 1.0
            prof["line_search_s"] += clock() - c3
            if cfg.rti_cycle_damping and dw_prev is not None and float(dw @ dw_prev) < -0.5 * float(
                    np.linalg.norm(dw) * np.linalg.norm(dw_prev)):
                alpha *= 0.5      # the step reverses the last one (a 2-cycle): to the middle of the two
            dw_prev = dw
            w += alpha * dw if alpha != 1.0 else dw
            if np.max(np.abs(dw[: self._step_test_n])) < cfg.rti_step_tol:
                converged, text = True, f"converged (step < {cfg.rti_step_tol:g})"
                break
            elapsed = time.perf_counter() - t0
            if time_budget_s is not None and elapsed > time_budget_s:
                break
            if cfg.rti_iteration_budget_s is not None and elapsed * (it + 1) / it > cfg.rti_iteration_budget_s:
                text = f"iteration budget ({it} iterations)"
                break                                 # the next iteration would end after the budget
        else:
            text = "rti step" if n_iter == 1 else f"iteration limit ({n_iter})"
        cost = self._f0 + float(self._c @ w + 0.5 * w @ self._H_times(w)) if status == Status.SOLVED else float("nan")
        return SolveOutcome(w, lam_g, lam_w, status, text, it, cost, converged)

    def _violation(self, g: np.ndarray) -> np.ndarray:
        return np.maximum(self.lbg - g, 0.0) + np.maximum(g - self.ubg, 0.0)

    def _line_search(self, w: np.ndarray, dw: np.ndarray, g: np.ndarray, lam_g: np.ndarray, p: np.ndarray) -> float:
        """Backtracking on the exact-penalty merit f(w) + nu |viol g(w)|_1 (Armijo, halving, at most
        ``rti_line_search_steps`` trials). The Gauss-Newton Hessian lacks the dynamics' curvature
        (eq. 11 is bilinear in q and u), which the multipliers scale up with the horizon: full
        steps then cycle (measured at N = 40: every solve at its iteration limit). A step of the
        QP is a descent direction of the merit, so a short enough one decreases it."""
        nu = 1.1 * float(np.max(np.abs(lam_g), initial=0.0)) + 1.0
        self._nu = nu = max(nu, 0.5 * (self._nu + nu))   # never far below the last one (no zig-zag)
        Hw = self._H_times(w)
        f0 = float(self._c @ w + 0.5 * w @ Hw)
        v0 = float(np.sum(self._violation(g)))
        phi0 = f0 + nu * v0
        slope = float((self._c + Hw) @ dw) - nu * v0      # the linearised step removes the violation
        if slope >= 0.0:
            return 1.0
        alpha = 1.0
        for _ in range(self.config.rti_line_search_steps):
            wt = w + alpha * dw
            gt = self._g(wt, p).full().ravel()
            phi = float(self._c @ wt + 0.5 * wt @ self._H_times(wt)) + nu * float(np.sum(self._violation(gt)))
            if phi <= phi0 + 1e-4 * alpha * slope:
                return alpha
            alpha *= 0.5
        return alpha

    def _H_times(self, w: np.ndarray) -> np.ndarray:
        """H w with the sparse H (block diagonal; a dense product would cost O(n^2) and threads)."""
        return np.bincount(self._H_rows, weights=self._H_vals * w[self._H_cols], minlength=w.shape[0])

    def _set_reference(self, p: np.ndarray) -> None:
        """The objective's quadratic form for reference p (the Gauss-Newton Hessian H, exact here)."""
        self._H = self._hess(p)
        self._H_qp = self._hess_qp(p) if self._hess_qp is not None else self._H
        rows, cols = self._H.sparsity().get_triplet()
        self._H_rows, self._H_cols = np.asarray(rows), np.asarray(cols)
        self._H_vals = np.asarray(self._H.nonzeros())
        f0, c = self._cost(np.zeros(self.ocp.nw), p)
        self._f0, self._c = float(f0), c.full().ravel()
        self._quad_p = p[:self.ocp.np_cost].copy()


class IpoptBackend:
    """The paper's solver: CasADi + IPOPT (MUMPS, exact Hessian), the NLP in SX."""

    name = "ipopt"

    def __init__(self, ocp: NmpcOcp, config: NmpcConfig):
        self.ocp, self.config = ocp, config
        t0 = time.perf_counter()
        nlp = ocp.nlp_sx()
        self.lbg, self.ubg = nlp["lbg"], nlp["ubg"]
        opts: dict[str, Any] = {
            "print_time": False, "error_on_fail": False,
            # bound_relax_factor 0: IPOPT's default relaxes every bound by 1e-8 (relative), i.e. it
            # would solve a slightly larger problem than the other backend (measured: 1.5e-6
            # relative cost difference at a state with an active joint-speed bound)
            "ipopt": {"print_level": 0, "sb": "yes", "tol": config.ipopt_tol, "max_iter": config.max_iter,
                      "linear_solver": "mumps", "hessian_approximation": "exact", "bound_relax_factor": 0.0},
        }
        if config.ipopt_hessian == "no_singularity_curvature":
            opts["hess_lag"] = _hessian_without(nlp, ocp.singularity_rows)
        self._opts = opts
        self._solver = ca.nlpsol("nmpc_ipopt", "ipopt", {k: nlp[k] for k in ("x", "p", "f", "g")}, opts)
        self._solver_budget: dict[float, ca.Function] = {}
        self.compile_info = CompileInfo(None, False, 0.0, 0)
        self.build_time_s = time.perf_counter() - t0
        self._nlp = {k: nlp[k] for k in ("x", "p", "f", "g")}

    def _solver_for(self, time_budget_s: float | None) -> ca.Function:
        """IPOPT with max_wall_time = the budget (one solver per budget value, built on first use)."""
        if time_budget_s is None:
            return self._solver
        key = round(float(time_budget_s), 6)
        if key not in self._solver_budget:
            opts = {**self._opts, "ipopt": {**self._opts["ipopt"], "max_wall_time": key}}
            self._solver_budget[key] = ca.nlpsol("nmpc_ipopt", "ipopt", self._nlp, opts)
        return self._solver_budget[key]

    def prepare(self, time_budget_s: float | None) -> None:
        """Build the solver for this budget now (not inside the loop)."""
        self._solver_for(time_budget_s)

    def solve(self, w0: np.ndarray, lam_g0: np.ndarray, lam_w0: np.ndarray, lbw: np.ndarray, ubw: np.ndarray,
              p: np.ndarray, time_budget_s: float | None, max_iterations: int | None = None) -> SolveOutcome:
        solver = self._solver_for(time_budget_s)
        r = solver(x0=w0, p=p, lbx=lbw, ubx=ubw, lbg=self.lbg, ubg=self.ubg, lam_x0=lam_w0, lam_g0=lam_g0)
        stats = solver.stats()
        text = str(stats.get("return_status", "?"))
        w = r["x"].full().ravel()
        if stats.get("success", False) or text in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            status, converged = Status.SOLVED, True
        elif text == "Maximum_WallTime_Exceeded" or text == "Maximum_CpuTime_Exceeded":
            status, converged = Status.TIME_BUDGET, False
        elif text == "Maximum_Iterations_Exceeded":
            status, converged = Status.NOT_CONVERGED, False
        else:
            status, converged = Status.SOLVER_FAILED, False
        if not np.all(np.isfinite(w)):
            status, converged = Status.NON_FINITE, False
        return SolveOutcome(w, r["lam_g"].full().ravel(), r["lam_x"].full().ravel(), status, text,
                            int(stats.get("iter_count", 0)), float(r["f"]), converged)


def _hessian_without(nlp: dict, rows: np.ndarray) -> ca.Function:
    """IPOPT's Hessian of the Lagrangian (upper triangle) with the second derivatives of the
    constraint rows ``rows`` left out: the NLP and its optimum are unchanged, only IPOPT's
    Newton steps see less curvature."""
    x, p, f, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
    keep = np.ones(g.shape[0])
    keep[np.asarray(rows, int)] = 0.0
    lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.shape[0])
    H = ca.triu(ca.hessian(lam_f * f + ca.dot(lam_g * ca.DM(keep), g), x)[0])
    return ca.Function("nmpc_hess_l", [x, p, lam_f, lam_g], [H], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])


def make_backend(ocp: NmpcOcp, config: NmpcConfig):
    if config.backend == "ipopt":
        return IpoptBackend(ocp, config)
    if config.backend == "rti":
        return RtiBackend(ocp, config)
    raise SolverError(f"NmpcConfig.backend: unknown backend {config.backend!r} (expected rti or ipopt)")
