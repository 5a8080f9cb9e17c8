"""Contact-free inverse kinematics on the collision model (pure: CasADi and IPOPT, no simulator).

One NLP over the base pose (x, y, yaw free) and q, for a goal pose (p_r, R_r):

    min_{x, y, yaw, q}  |p_world_ee - p_r|^2 + (3 - tr(R_world_ee R_r^T))      (1 m^2 ~ 1 of E^theta, eq. 16)
    s.t.  q_lower <= q <= q_upper,   det(J J^T) >= threshold                   (15c), (15e)
          d(sphere_i, body) >= rho_i + margin   for the pairs that can meet (CONSTRAINED_PAIRS)

the spheres the arm's covering spheres (``CollisionModel.spheres``: they contain the links'
cylinders), the bodies the chassis box, the wheels, the WAM base box, the floor, the other arm
spheres and the obstacles (``signed_distance_sx``; the chassis' footprint circles against
obstacles that reach below its top). Two users, one implementation: the reachability study
(``mmpc.tools.reachability``: many seeds, every optimum then verified on the exact shapes) and
the planner's posture recovery (``mmpc.planner.posture``: a few seeds, the OCP's margins and
limits, bounded in time).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import casadi as ca
import numpy as np

from mmpc.model.collision import INFLATION_M, CollisionModel
from mmpc.model.obstacles import Obstacle, footprint_signed_distance_sx, signed_distance_sx, size3
from mmpc.model.robot import cached_robot
from mmpc.model.symbolic import symbolic_kinematics
from mmpc.model.variants import check_variant, srdf_path

__all__ = ["POS_TOL_M", "ORI_TOL", "CONSTRAINED_PAIRS", "IkSolution", "ContactFreeIk"]

POS_TOL_M = 1e-4   # |p_world_ee - p_r| of a pose that reaches the goal, m
ORI_TOL = 1e-8     # E^theta of a pose that reaches the goal (an angle of about 1e-4 rad)

#: Which covering spheres are kept off which bodies. From the measurement with the exact shapes
#: over random q (prompts/collision_api.md; tests/test_model_collision.py): the chassis meets
#: wam_link3..7, the wheels wam_link4..7, the floor wam_link5..7, the WAM base wam_link6..7,
#: wam_link3 meets wam_link6..7; the wrist bodies never meet each other (and their inflated
#: spheres would overlap at rest), the shoulder links (1, 2) never leave their place. Here the
#: floor and the wheels take wam_link3..7 (harmless where they cannot meet, safer where the
#: measurement's random q missed a corner). Only pairs the SRDF checks are constrained.
CONSTRAINED_PAIRS: dict[str, tuple[str, ...]] = {
    "base_link": ("wam_link3", "wam_link4", "wam_link5", "wam_link6", "wam_link7"),
    "wheel": ("wam_link3", "wam_link4", "wam_link5", "wam_link6", "wam_link7"),
    "floor": ("wam_link3", "wam_link4", "wam_link5", "wam_link6", "wam_link7"),
    "wam_base": ("wam_link6", "wam_link7"),
    "wam_link3": ("wam_link6", "wam_link7"),
}


@dataclass(frozen=True)
class IkSolution:
    """One IPOPT optimum, judged by the NLP's own functions (the model's, not the exact shapes)."""

    base_pose: np.ndarray         # (3,) x_m, y_m, yaw_rad
    q: np.ndarray                 # (7,) rad
    position_error_m: float       # |p_world_ee - p_r| (symbolic FK)
    orientation_error: float      # E^theta, eq. (16)
    min_row: float                # the smallest constraint row minus its bound (>= 0: feasible)
    status: str                   # IPOPT's return status
    seed: int                     # which start it came from (0: the first one given)

    @property
    def reaches(self) -> bool:
        """At the goal (POS_TOL_M, ORI_TOL) with every row kept (to IPOPT's constraint tolerance)."""
        return self.position_error_m < POS_TOL_M and self.orientation_error < ORI_TOL and self.min_row >= -1e-6


class ContactFreeIk:
    """The IK NLP of one variant (module doc), built once, solved from any start.

    ``margin_m``: clearance beyond the spheres (the OCP's ``collision_self_margin_m`` for the
    planner and the goal sets); ``q_lower`` / ``q_upper``: the joint limits (default the URDF's;
    the OCP's are backed off by ``joint_limit_margin_rad``); ``threshold``: det(J J^T)'s bound."""

    def __init__(self, variant: str, threshold: float, *, collision: bool = True, inflation_m: float = INFLATION_M,
                 obstacles: Sequence[Obstacle] = (), margin_m: float = 0.0, q_lower=None, q_upper=None,
                 max_iter: int = 300):
        self.variant = check_variant(variant)
        self.collision = bool(collision)
        self.inflation_m = float(inflation_m)
        self.obstacles = tuple(obstacles)
        self.threshold = float(threshold)
        self.margin_m = float(margin_m)
        self.robot = robot = cached_robot(variant)
        kin = symbolic_kinematics(variant)
        self.col = CollisionModel(robot, srdf_path(variant).read_text(), inflation_m, kinematics=kin)
        self.q_lower = np.asarray(robot.q_lower if q_lower is None else q_lower, float)
        self.q_upper = np.asarray(robot.q_upper if q_upper is None else q_upper, float)

        w = ca.SX.sym("w", 10)              # x_m, y_m, yaw_rad, q (7)
        x, y, yaw, q = w[0], w[1], w[2], w[3:10]
        p_goal, R_goal = ca.SX.sym("p_goal", 3), ca.SX.sym("R_goal", 3, 3)
        c, s = ca.cos(yaw), ca.sin(yaw)
        R_wb = ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
        p_wb = ca.vertcat(x, y, robot.base_height_m)
        p_be, R_be = kin.fk_base_ee_fn(q)
        p_we, R_we = p_wb + R_wb @ p_be, R_wb @ R_be
        e_p = p_we - p_goal
        E_theta = 3 - ca.trace(R_we @ R_goal.T)                      # eq. (16)
        f = ca.sumsqr(e_p) + E_theta

        g, lbg = [], []
        # det(J J^T) >= threshold (eq. 15e), scaled to order 1; a hair above it so that an exact
        # check (>= threshold) passes at IPOPT's tolerance
        g.append(kin.manipulability_fn(q) / self.threshold)
        lbg.append(1.0 + 1e-4)
        if self.collision:
            g_col = self.contact_rows(q, p_wb, R_wb, self.margin_m)
            g += g_col
            lbg += [1e-6] * len(g_col)
        P = ca.vertcat(p_goal, ca.vec(R_goal))
        opts: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-14,
                                "ipopt.acceptable_tol": 1e-10, "ipopt.acceptable_iter": 5, "ipopt.max_iter": max_iter,
                                "ipopt.constr_viol_tol": 1e-8}
        self.solver = ca.nlpsol("reach_ik", "ipopt", {"x": w, "p": P, "f": f, "g": ca.vertcat(*g)}, opts)
        # the second IK, for a goal out of reach: the least position error with the orientation
        # held at the goal's (E^theta <= ORI_TOL / 2), under the same constraints
        self.solver_position = ca.nlpsol("reach_ik_position", "ipopt",
                                         {"x": w, "p": P, "f": ca.sumsqr(e_p), "g": ca.vertcat(*g, E_theta / ORI_TOL)},
                                         opts)
        self.lbx = np.r_[-np.inf, -np.inf, -2 * math.pi, self.q_lower]
        self.ubx = np.r_[np.inf, np.inf, 2 * math.pi, self.q_upper]
        self.lbg = np.array(lbg)
        self.fk_fn = ca.Function("fk_world", [w], [p_we, R_we])
        self._rows_fn = ca.Function("ik_rows", [w], [ca.vertcat(*g)])
        self._rows_maps: dict[int, ca.Function] = {}

    def contact_rows(self, q, p_wb, R_wb, margin_m: float) -> list:
        """Signed distance minus radius minus margin, one row a (sphere, body) pair that can meet."""
        col = self.col
        C = col.sphere_centers_base_sx(q)                      # 3 x n in base_link
        links, radii = list(col.sphere_links), col.sphere_radii_m
        checked = {frozenset(p) for p in col.checked_pairs}
        rows = []
        poses0 = self.robot.link_poses_base(np.zeros(7))
        for body, arm in CONSTRAINED_PAIRS.items():
            for i, link in enumerate(links):
                if link not in arm:
                    continue
                ci, ri = C[:, i], radii[i] + margin_m
                if body == "floor":
                    rows.append(ci[2] - col.floor_z_base_m - ri)
                elif body in ("base_link", "wam_base"):
                    if frozenset((body, link)) not in checked:
                        continue
                    for b, centre, size in col.base_boxes():
                        if b == body:
                            rows.append(signed_distance_sx("box", ci, ca.DM(centre), ca.DM(size), 0.0) - ri)
                elif body == "wheel":
                    for b in col.base_links:
                        if not b.startswith("wheel_") or frozenset((b, link)) not in checked:
                            continue
                        p_b, R_b = poses0[b]
                        for prim in col.primitives[b]:
                            R_bs = R_b @ prim.R_link_shape           # the wheel's axis is its shape's z
                            o = p_b + R_b @ np.asarray(prim.xyz_m)
                            local = ca.DM(R_bs.T) @ (ci - ca.DM(o))   # the cylinder upright at the origin
                            rows.append(signed_distance_sx("cylinder", local, ca.DM.zeros(3),
                                                           ca.DM([prim.size_m[0], prim.size_m[1], 0.0]), 0.0) - ri)
                else:  # another arm link's spheres
                    if frozenset((body, link)) not in checked:
                        continue
                    for j, other in enumerate(links):
                        if other == body:
                            rows.append(ca.norm_2(ci - C[:, j]) - ri - radii[j])
        for ob in self.obstacles:                               # every sphere, and the base's footprint
            ob_centre, ob_size = ca.DM(ob.center_world_m), ca.DM(size3(ob))
            for i in range(len(links)):
                p_i = p_wb + R_wb @ C[:, i]
                rows.append(signed_distance_sx(ob.kind, p_i, ob_centre, ob_size, ob.yaw_rad) - radii[i] - margin_m)
            top_world = self.robot.base_height_m + float(col.chassis_box[0][2] + col.chassis_box[1][2] / 2)
            if ob.bottom_world_m < top_world:
                fc, fr = col.footprint_circles()
                for k in range(len(fc)):
                    p_k = p_wb[0:2] + R_wb[0:2, 0:2] @ ca.DM(fc[k])
                    rows.append(footprint_signed_distance_sx(ob.kind, p_k, ob_centre, ob_size, ob.yaw_rad) - fr - margin_m)
        return rows

    # ------------------------------------------------------------------ solving
    def solve_from(self, p_goal, R_goal, w0, orientation_held: bool = False) -> tuple[np.ndarray, str]:
        """IPOPT from ``w0`` (10: x, y, yaw, q); (w*, IPOPT's return status). ``orientation_held``:
        the second IK (least position error at the goal's orientation)."""
        P = np.r_[np.asarray(p_goal, float), np.asarray(R_goal, float).reshape(-1, order="F")]
        solver = self.solver_position if orientation_held else self.solver
        lbg = np.r_[self.lbg, -np.inf] if orientation_held else self.lbg
        ubg = np.r_[np.full(len(self.lbg), np.inf), 0.5] if orientation_held else np.inf
        w0 = np.clip(np.asarray(w0, float), self.lbx, self.ubx)
        sol = solver(x0=w0, p=P, lbx=self.lbx, ubx=self.ubx, lbg=lbg, ubg=ubg)
        return np.array(sol["x"]).reshape(-1), str(solver.stats().get("return_status", ""))

    def judge(self, p_goal, R_goal, w: np.ndarray, status: str = "", seed: int = 0) -> IkSolution:
        """An optimum judged by the NLP's own functions: its errors and its worst row."""
        p, R = self.fk_fn(w)
        p, R = np.asarray(p, float).reshape(3), np.asarray(R, float)
        rows = np.asarray(self._rows_fn(w), float).reshape(-1) - self.lbg
        return IkSolution(np.array(w[:3], float), np.array(w[3:], float),
                          float(np.linalg.norm(p - np.asarray(p_goal, float))),
                          float(3.0 - np.trace(R @ np.asarray(R_goal, float).T)),
                          float(np.min(rows)) if rows.size else 0.0, status, seed)

    def rows(self, W: np.ndarray) -> np.ndarray:
        """The constraint rows minus their bounds at each column of ``W`` (10 x n: x, y, yaw, q), (m, n)."""
        W = np.asarray(W, float).reshape(10, -1)
        return np.asarray(self._rows_map(W.shape[1])(W), float) - self.lbg[:, None]

    def _rows_map(self, n: int):
        fn = self._rows_maps.get(n)
        if fn is None:
            fn = self._rows_maps[n] = self._rows_fn.map(n)
        return fn

    def seed(self, p_goal, rng: np.random.Generator) -> np.ndarray:
        """A random start: q uniform within the limits, yaw uniform, the base placed so that the
        tool is above or below the goal."""
        lo, hi = self.q_lower, self.q_upper
        q = lo + (hi - lo) * rng.uniform(0.02, 0.98, 7)
        yaw = rng.uniform(-math.pi, math.pi)
        p_be, _ = self.robot.fk_base_ee(q)
        c, s = math.cos(yaw), math.sin(yaw)
        xy = np.asarray(p_goal, float)[:2] - np.array([c * p_be[0] - s * p_be[1], s * p_be[0] + c * p_be[1]])
        return np.r_[xy, yaw, q]
