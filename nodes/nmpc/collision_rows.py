"""The OCP's minimum-distance rows (issue 13): the arm's covering spheres against the robot's
own body, the floor and the obstacles, as CasADi functions of the prediction state.

Every row is a clearance in centimetres, beyond the safety margin (row >= 0 is safe):

    self rows (q only, base_link)        100 (sd_box(c_i(q); chassis or wam_base box) - r_i - m_self)
                                         100 (c_i,z(q) - z_floor - r_i - m_self)
                                         100 (|c_i(q) - c_j(q)| - r_i - r_j - m_self)
    world rows (x = [p_world_ee, theta, q, yaw], obstacle parameters P)
                                         100 (sd_o(c_i^world) - r_i - margin)              each sphere i, slot o
                                         100 (sd2_o(b_m^world) - rho_m - margin)           each footprint circle m, slot o

with the world centres from the state, since the base position is not a state:

    p_world_base = p_world_ee - Rz(yaw) p_base_ee(q)
    c_i^world    = p_world_base + Rz(yaw) c_i(q) = p_world_ee + Rz(yaw) (c_i(q) - p_base_ee(q))

Which pairs: the link pairs the collision API measured as able to meet (base_link vs wam_link3..7,
floor vs wam_link5..7, wam_base vs wam_link6..7, wam_link3 vs wam_link6..7; the wheels lie inside
the chassis box's footprint and under it, so the chassis rows cover them), and of their spheres
only those that come within ``prune_m`` of each other over a seeded sample of the joint space
(the rest cannot meet: keeping them would only cost solve time).

Broad phase: the OCP does not carry every candidate row (33 self rows a point and 192 world
rows for 8 slots would be 270 rows a stage: a 22 ms RTI median, measured). It carries
``k_self`` self rows at each point and ``k_world`` world rows at each end point, each a
selection ``S @ rows`` with a one-hot selector S that is a parameter: the controller picks,
every solve, the candidates with the least clearance over the measured state and the warm
start's predicted states (:meth:`CollisionRows.select`). IPOPT and the RTI solve the same NLP
(the selectors are parameters of both); the controller's next-instant check covers every
candidate row.

Obstacle slots: ``MAX_OBSTACLES`` slots of ``OBSTACLE_PARAMS`` parameters each, [one-hot kind
(box, sphere, cylinder), centre (3), size3 (3), yaw]; the distance of a slot is the kind-weighted
sum of the three signed distances, so one slot serves every kind. An unused slot is parked far
away and its rows are switched off through their lower bounds (the controller, per solve).
"""
from __future__ import annotations

from typing import Sequence

import casadi as ca
import numpy as np

from mmpc.errors import ConfigError
from mmpc.model.collision import CollisionModel
from mmpc.model.obstacles import (KINDS, MAX_OBSTACLES, Obstacle, footprint_signed_distance_sx, signed_distance_sx,
                                  size3)
from mmpc.model.prediction import NX, rot_z_sx
from mmpc.model.prediction import StateIndex as XI  # named views of the 20-state (p, theta, q, yaw)
from mmpc.model.symbolic import SymbolicKinematics

__all__ = ["CollisionRows", "OBSTACLE_PARAMS", "CM_PER_M", "obstacle_parameters", "PAIR_LINKS"]

CM_PER_M = 100.0            # rows are clearances in cm: O(1) next to the other rows' scales
OBSTACLE_PARAMS = 10        # one-hot kind (3), centre (3), size3 (3), yaw (1)
_KIND_ORDER = tuple(KINDS)  # ("box", "sphere", "cylinder")
_PARKED = Obstacle("parked", "sphere", (0.0, 0.0, -100.0), (0.1,))   # 100 m under the floor

#: Link pairs that can meet (measured with the exact shapes over random q; the collision API).
PAIR_LINKS = {
    "chassis": ("wam_link3", "wam_link4", "wam_link5", "wam_link6", "wam_link7"),
    "floor": ("wam_link5", "wam_link6", "wam_link7"),
    "wam_base": ("wam_link6", "wam_link7"),
    "self": (("wam_link3",), ("wam_link6", "wam_link7")),
}


def obstacle_parameters(obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray]:
    """(P (MAX_OBSTACLES * OBSTACLE_PARAMS,), used (MAX_OBSTACLES,) bool): the slots' parameters,
    unused slots parked far away. Raises ConfigError beyond MAX_OBSTACLES."""
    obstacles = tuple(obstacles)
    if len(obstacles) > MAX_OBSTACLES:
        raise ConfigError(f"Nmpc.set_obstacles: {len(obstacles)} obstacles, at most {MAX_OBSTACLES} are supported")
    P = np.zeros((MAX_OBSTACLES, OBSTACLE_PARAMS))
    used = np.zeros(MAX_OBSTACLES, bool)
    for o in range(MAX_OBSTACLES):
        ob = obstacles[o] if o < len(obstacles) else _PARKED
        if not isinstance(ob, Obstacle):
            raise ConfigError(f"Nmpc.set_obstacles: item {o}: expected an Obstacle (mmpc.model.obstacles), got "
                              f"{type(ob).__name__}")
        P[o, _KIND_ORDER.index(ob.kind)] = 1.0
        P[o, 3:6] = ob.center_world_m
        P[o, 6:9] = size3(ob)
        P[o, 9] = ob.yaw_rad
        used[o] = o < len(obstacles)
    return P.reshape(-1), used


def sd_numpy(ob: Obstacle, points: np.ndarray, footprint: bool = False) -> np.ndarray:
    """Signed distances (m) of points (n, 3) to an obstacle, vectorised (the formulas of
    mmpc.model.obstacles, without their 1e-12 floor); ``footprint``: in the ground plane."""
    d = np.asarray(points, float)[:, : (2 if footprint else 3)] - np.asarray(ob.center_world_m)[: (2 if footprint else 3)]
    size = size3(ob)
    if ob.kind == "sphere" or (footprint and ob.kind == "cylinder"):
        return np.linalg.norm(d, axis=1) - size[0]
    if ob.kind == "cylinder":
        a = np.stack([np.linalg.norm(d[:, :2], axis=1) - size[0], np.abs(d[:, 2]) - size[1] / 2], axis=1)
    else:
        c, s = np.cos(ob.yaw_rad), np.sin(ob.yaw_rad)
        local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]] + ([d[:, 2]] if not footprint else []), 1)
        a = np.abs(local) - size[: local.shape[1]] / 2
    return np.linalg.norm(np.maximum(a, 0), axis=1) + np.minimum(a.max(axis=1), 0)


def _slot_distance(P_o, point, footprint: bool):
    """Kind-weighted signed distance (m) of a point to slot P_o (3-D, or 2-D in the ground plane)."""
    center, size, yaw = P_o[3:6], P_o[6:9], P_o[9]
    fn = footprint_signed_distance_sx if footprint else signed_distance_sx
    return sum(P_o[i] * fn(kind, point, center, size, yaw) for i, kind in enumerate(_KIND_ORDER))


class CollisionRows:
    """The minimum-distance rows of one robot (module doc), as SX casadi.Functions."""

    def __init__(self, collision: CollisionModel, kin: SymbolicKinematics, margin_m: float, self_margin_m: float,
                 k_self: int = 8, k_world: int = 8, k_foot: int = 4, prune_m: float = 0.05, samples: int = 4000, seed: int = 0):
        self.collision, self.margin_m, self.self_margin_m = collision, float(margin_m), float(self_margin_m)
        self.k_self, self.k_world, self.k_foot = int(k_self), int(k_world), int(k_foot)
        col = collision
        q = ca.SX.sym("q", 7)
        C = col.sphere_centers_base_sx(q)                        # 3 x n, base_link
        r = col.sphere_radii_m
        links = col.sphere_links
        n = len(r)
        # --- which spheres / pairs can meet: a seeded sample of the joint space
        robot = col.robot
        rng = np.random.default_rng(seed)
        Q = rng.uniform(np.asarray(robot.q_lower), np.asarray(robot.q_upper), (samples, 7))
        centres_fn = ca.Function("c", [q], [ca.vec(C)]).map(samples)
        Cs = np.asarray(centres_fn(Q.T)).reshape(3, n, samples, order="F").transpose(2, 1, 0)   # K, n, 3
        boxes = {link: (c, s) for link, c, s in col.base_boxes()}
        chassis_c, chassis_s = col.chassis_box
        z_floor = col.floor_z_base_m

        def sd_box_np(p, c, s):
            a = np.abs(p - c) - s / 2
            return np.linalg.norm(np.maximum(a, 0), axis=-1) + np.minimum(a.max(-1), 0)

        rows, labels = [], []
        m = self.self_margin_m

        def sd_box_sx(p, c, s):
            return signed_distance_sx("box", p, ca.DM(c), ca.DM(s), 0.0)

        for i in range(n):
            if links[i] in PAIR_LINKS["chassis"] and np.min(sd_box_np(Cs[:, i], chassis_c, chassis_s) - r[i]) < prune_m:
                rows.append(sd_box_sx(C[:, i], chassis_c, chassis_s) - r[i] - m)
                labels.append(f"base_link/{links[i]}#{i}")
        if "wam_base" in boxes:
            c, s = boxes["wam_base"]
            for i in range(n):
                if links[i] in PAIR_LINKS["wam_base"] and np.min(sd_box_np(Cs[:, i], c, s) - r[i]) < prune_m:
                    rows.append(sd_box_sx(C[:, i], c, s) - r[i] - m)
                    labels.append(f"wam_base/{links[i]}#{i}")
        for i in range(n):
            if links[i] in PAIR_LINKS["floor"] and np.min(Cs[:, i, 2] - z_floor - r[i]) < prune_m:
                rows.append(C[2, i] - z_floor - r[i] - m)
                labels.append(f"floor/{links[i]}#{i}")
        a_links, b_links = PAIR_LINKS["self"]
        for i in range(n):
            for j in range(n):
                if links[i] in a_links and links[j] in b_links:
                    d = np.linalg.norm(Cs[:, i] - Cs[:, j], axis=-1) - r[i] - r[j]
                    if np.min(d) < prune_m:
                        rows.append(ca.sqrt(ca.sumsqr(C[:, i] - C[:, j]) + 1e-12) - r[i] - r[j] - m)
                        labels.append(f"{links[i]}#{i}/{links[j]}#{j}")
        self.self_fn = ca.Function("mmpc_coll_self", [q], [CM_PER_M * ca.vertcat(*rows)], ["q"], ["rows_cm"])
        m = self.margin_m
        # --- world rows (broad phase: each OCP row carries its obstacle and a one-hot sphere choice)
        x = ca.SX.sym("x", NX)
        p_ee, qx, yaw = x[XI.p], x[XI.q], x[XI.yaw.start]
        Rb = rot_z_sx(yaw)
        p_base_ee = kin.fk_base_ee_fn(qx)[0]
        Cx = col.sphere_centers_base_sx(qx)
        p_world_base = p_ee - Rb @ p_base_ee                  # the base position from the state
        C_world = ca.repmat(p_world_base, 1, n) + Rb @ Cx      # 3 x n sphere centres, world
        circles, rho = col.footprint_circles()
        self.circles_base_m, self.circle_radius_m = np.asarray(circles, float), float(rho)
        n_c = len(circles)
        B_world = ca.repmat(p_world_base[0:2], 1, n_c) + Rb[0:2, 0:2] @ ca.DM(self.circles_base_m.T)   # 2 x n_c
        self.n_row_params = OBSTACLE_PARAMS + n          # obstacle, one-hot sphere
        self.n_foot_params = OBSTACLE_PARAMS + n_c       # obstacle, one-hot circle
        Pw = ca.SX.sym("Pw", self.k_world * self.n_row_params)
        Pf = ca.SX.sym("Pf", self.k_foot * self.n_foot_params)
        wrows = []
        r_dm = ca.DM(r)
        for k in range(self.k_world):
            P_k = Pw[k * self.n_row_params:(k + 1) * self.n_row_params]
            a = P_k[OBSTACLE_PARAMS:]
            c = C_world @ a                                      # the chosen sphere's centre
            wrows.append(_slot_distance(P_k[:OBSTACLE_PARAMS], c, False) - ca.dot(r_dm, a) - m * ca.sum1(a))
        for k in range(self.k_foot):
            P_k = Pf[k * self.n_foot_params:(k + 1) * self.n_foot_params]
            a = P_k[OBSTACLE_PARAMS:]
            b = B_world @ a
            wrows.append(_slot_distance(P_k[:OBSTACLE_PARAMS], b, True) - (rho + m) * ca.sum1(a))
        self.world_sel_fn = ca.Function("mmpc_coll_world_sel", [x, ca.vertcat(Pw, Pf)], [CM_PER_M * ca.vertcat(*wrows)],
                                        ["x", "P"], ["rows_cm"])
        self.labels = tuple(labels)
        self.n_self = len(labels)
        #: world z of the highest base-fixed box (an obstacle lower than this meets the base's sides)
        self.base_top_world_m = float(max(c[2] + s[2] / 2 for c, s in boxes.values()) + robot.base_height_m)
        # the selected self rows (broad phase): S (k x n, column-major in the parameter vector) @ rows
        S_self = ca.SX.sym("S_self", self.k_self * self.n_self)
        self.self_sel_fn = ca.Function("mmpc_coll_self_sel", [q, S_self],
                                       [ca.reshape(S_self, self.k_self, self.n_self) @ self.self_fn(q)],
                                       ["q", "S"], ["rows_cm"])
        self.n_params = self.k_self * self.n_self + self.k_world * self.n_row_params + self.k_foot * self.n_foot_params
        #: every self row at 3 points (q as 7x3 columns); Nmpc swaps in a compiled copy (codegen)
        self.self_map = self.self_fn.map(3)
        self._centres_world_fn = ca.Function("c_world", [x], [C_world, B_world])
        self._p_world_base_fn = ca.Function("p_world_base", [x], [p_world_base])

    # ------------------------------------------------------------------ numeric (broad phase, checks)
    def world_clearances(self, x, obstacles: Sequence[Obstacle]) -> tuple[np.ndarray, np.ndarray]:
        """(spheres (n_obst, n), circles (n_obst, n_c)): clearances (m, margin NOT included; < 0 is a
        contact) of the spheres and of the footprint circles to each obstacle, at state x. A
        circle's clearance is +inf for an obstacle above the base's boxes."""
        C, B = (np.asarray(v) for v in self._centres_world_fn(np.asarray(x, float)))
        r = self.collision.sphere_radii_m
        sph = np.array([sd_numpy(ob, C.T) - r for ob in obstacles]).reshape(len(obstacles), -1)
        cir = np.array([sd_numpy(ob, B.T, footprint=True) - self.circle_radius_m
                        if ob.bottom_world_m < self.base_top_world_m else np.full(B.shape[1], np.inf)
                        for ob in obstacles]).reshape(len(obstacles), -1)
        return sph, cir

    def self_clearances(self, q_points) -> np.ndarray:
        """(len(q_points), n_self) clearances (cm, self margin included: < 0 violates it) of every self row."""
        Q = np.asarray(q_points, float)
        out = []
        for i in range(0, len(Q), 3):
            chunk = Q[i:i + 3]
            pad = np.vstack([chunk, np.repeat(chunk[-1:], 3 - len(chunk), axis=0)])
            out.append(np.asarray(self.self_map(pad.T)).reshape(self.n_self, 3)[:, :len(chunk)].T)
        return np.vstack(out)

    def select(self, X: np.ndarray, obstacles: Sequence[Obstacle]) -> np.ndarray:
        """Broad phase: the collision parameters [S_self, world rows, footprint rows] for the
        candidates with the least clearance over the states X (the measured state, the middle and the
        end of the first guess). Rows left over select nothing (a zero row)."""
        X = np.asarray(X, float)
        picks = X[[0, len(X) // 2, -1]]
        self_rows = self.self_clearances(picks[:, 12:19]).min(axis=0)
        S_self = np.zeros((self.k_self, self.n_self))
        order = np.argsort(self_rows)[: self.k_self]
        S_self[np.arange(order.size), order] = 1.0
        Pw = np.zeros((self.k_world, self.n_row_params))
        Pf = np.zeros((self.k_foot, self.n_foot_params))
        if obstacles:
            P_obst = obstacle_parameters(obstacles)[0].reshape(MAX_OBSTACLES, OBSTACLE_PARAMS)
            sph, cir = (np.minimum.reduce(v) for v in zip(*(self.world_clearances(x, obstacles) for x in picks)))
            for rows, table, n_p in ((sph, Pw, self.n_row_params), (cir, Pf, self.n_foot_params)):
                flat = np.argsort(rows, axis=None)[: table.shape[0]]
                for k, idx in enumerate(flat):
                    o, i = np.unravel_index(idx, rows.shape)
                    if not np.isfinite(rows[o, i]):
                        break
                    table[k, :OBSTACLE_PARAMS] = P_obst[o]
                    table[k, OBSTACLE_PARAMS + i] = 1.0
        return np.concatenate([S_self.reshape(-1, order="F"), Pw.reshape(-1), Pf.reshape(-1)])

    def sphere_centers_world(self, x) -> np.ndarray:
        """(n, 3) the spheres' world centres as the OCP computes them from a prediction state."""
        return np.asarray(self._centres_world_fn(np.asarray(x, float))[0]).T

    def p_world_base(self, x) -> np.ndarray:
        return np.asarray(self._p_world_base_fn(np.asarray(x, float))).ravel()
