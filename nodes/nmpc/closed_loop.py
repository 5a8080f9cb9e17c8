"""The NMPC in an in-process closed loop with a kinematic plant (no transport, no noise).

The plant integrates the EXACT kinematics, not the prediction model: the base pose for the
twist held over tau (exact for a constant body twist), q += tau qdot, the end-effector pose
from the numeric forward kinematics of the URDF (pinocchio). So the loop sees the Euler
model's prediction error, as a real robot would.

    result = run_scenario(load_scenarios()[1], Nmpc(robot, NmpcConfig()))
    result.settled_at_s, result.converged, result.max_box_violation_m

Convergence (Section 4): position error below 1 mm and E^theta = 3 - tr(R R_r^T) below 1e-5,
staying there: ``settled_at_s`` is the start of the final run of steps inside both
thresholds, which must last ``hold_s`` (or to the end of the run).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from mmpc.model.metrics import (ORIENTATION_THRESHOLD, POSITION_THRESHOLD_M, integrate_base_pose,
                                orientation_error, position_error_m, settling_index, u_violation,
                                within_thresholds)
from mmpc.model.robot import RobotModel
from mmpc.model.scenarios import Scenario
from mmpc.nmpc.controller import MeasuredState, Nmpc, NmpcResult

__all__ = ["KinematicPlant", "integrate_base_pose", "ClosedLoopResult", "run_scenario",
           "POSITION_THRESHOLD_M", "ORIENTATION_THRESHOLD"]

class KinematicPlant:
    """A perfect kinematic robot: the commanded speeds happen exactly."""

    def __init__(self, robot: RobotModel, base_pose, q):
        self.robot = robot
        self.base_pose = np.asarray(base_pose, float).copy()
        self.q = np.asarray(q, float).copy()

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.robot.fk_world_ee(self.base_pose, self.q)

    def measure(self) -> MeasuredState:
        p, R = self.ee_pose()
        return MeasuredState(self.base_pose.copy(), self.q.copy(), p, R)

    def step(self, u: np.ndarray, qdot: np.ndarray, tau_s: float) -> None:
        self.base_pose = integrate_base_pose(self.base_pose, u, tau_s)
        self.q = self.q + tau_s * np.asarray(qdot, float)


@dataclass
class ClosedLoopResult:
    scenario: int
    backend: str
    tau_s: float
    t_s: np.ndarray                    # (K,) time of each measurement
    position_error_m: np.ndarray       # (K,)
    orientation_error: np.ndarray      # (K,) E^theta, eq. (16)
    p_world_ee: np.ndarray             # (K, 3)
    manipulability: np.ndarray         # (K,) det(J J^T) at the plant
    solve_time_s: np.ndarray           # (K-1,) per solve, wall time
    solve_cpu_time_s: np.ndarray       # (K-1,) per solve, CPU time of this process
    iterations: np.ndarray             # (K-1,)
    status: np.ndarray                 # (K-1,) Status codes
    fallback: list[str]                # (K-1,)
    u_violation: np.ndarray            # (K-1,) max relative excess of the applied command over U (<= 0 inside)
    joint_violation_rad: np.ndarray    # (K,) how far q is outside its limits (0 inside)
    box_violation_m: np.ndarray        # (K,) how far the ee is outside the REAL box (0 inside)
    settled_at_s: float | None
    hold_s: float
    t_max_s: float
    wall_time_s: float
    results: list[NmpcResult] = field(default_factory=list, repr=False)
    states: list[MeasuredState] = field(default_factory=list, repr=False)

    @property
    def converged(self) -> bool:
        return self.settled_at_s is not None and self.settled_at_s <= self.t_max_s

    @property
    def failures(self) -> int:
        return int(np.count_nonzero(self.status != 0))

    @property
    def max_u_violation(self) -> float:
        return float(np.max(self.u_violation)) if self.u_violation.size else 0.0

    @property
    def max_joint_violation_rad(self) -> float:
        return float(np.max(self.joint_violation_rad))

    @property
    def max_box_violation_m(self) -> float:
        return float(np.max(self.box_violation_m))

    def summary(self) -> dict:
        st = self.solve_time_s * 1e3
        return {
            "scenario": self.scenario, "backend": self.backend, "converged": self.converged,
            "settled_at_s": self.settled_at_s, "steps": int(st.size),
            "final_position_error_m": float(self.position_error_m[-1]),
            "final_orientation_error": float(self.orientation_error[-1]),
            "solve_ms_median": float(np.median(st)), "solve_ms_p99": float(np.percentile(st, 99)),
            "solve_ms_max": float(np.max(st)), "solve_ms_std": float(np.std(st)),
            "iterations_mean": float(np.mean(self.iterations)), "failures": self.failures,
            "fallbacks": {k: self.fallback.count(k) for k in ("none", "shifted", "zero")},
            "max_u_violation": self.max_u_violation, "max_joint_violation_rad": self.max_joint_violation_rad,
            "max_box_violation_m": self.max_box_violation_m,
            "min_manipulability": float(np.min(self.manipulability[1:])) if self.manipulability.size > 1 else None,
        }


def run_scenario(scenario: Scenario, nmpc: Nmpc, *, t_max_s: float = 180.0, hold_s: float = 10.0,
                 stop_when_settled: bool = True, keep_results: bool = False,
                 keep_states: bool = False) -> ClosedLoopResult:
    """Run one Table 1 scenario: at most t_max_s + hold_s of simulated time, one solve per tau."""
    robot, cfg = nmpc.robot, nmpc.config
    tau = cfg.tau_s
    plant = KinematicPlant(robot, scenario.initial_base_pose, scenario.initial_q)
    p_ref, R_ref = scenario.p_ref, scenario.R_ref
    box_lo, box_hi = np.asarray(cfg.ee_box_lower_m, float), np.asarray(cfg.ee_box_upper_m, float)
    H, omega_max, qdot_max = np.asarray(robot.H), float(robot.omega_max_rad_s), np.asarray(robot.qdot_max_rad_s)
    q_lo, q_hi = np.asarray(robot.q_lower), np.asarray(robot.q_upper)
    n_steps = int(np.ceil((t_max_s + hold_s) / tau - 1e-9))
    hold_steps = int(np.ceil(hold_s / tau - 1e-9))
    rec: dict[str, list] = {k: [] for k in ("t", "e_p", "e_r", "p", "m", "jv", "bv", "st", "ct", "it", "status", "fb", "uv")}
    results: list[NmpcResult] = []
    states: list[MeasuredState] = []
    nmpc.reset()
    inside_since: int | None = None
    t_wall = time.perf_counter()

    def measure(k: int) -> MeasuredState:
        m = plant.measure()
        e_p = position_error_m(m.p_world_ee, p_ref)
        e_r = orientation_error(m.R_world_ee, R_ref)
        rec["t"].append(k * tau)
        rec["e_p"].append(e_p)
        rec["e_r"].append(e_r)
        rec["p"].append(m.p_world_ee)
        rec["m"].append(robot.manipulability(m.q))
        rec["jv"].append(float(np.max(np.maximum(np.maximum(q_lo - m.q, m.q - q_hi), 0.0))))
        rec["bv"].append(float(np.max(np.maximum(np.maximum(box_lo - m.p_world_ee, m.p_world_ee - box_hi), 0.0))))
        return m

    m = measure(0)
    for k in range(n_steps):
        inside = within_thresholds(rec["e_p"][-1], rec["e_r"][-1])
        inside_since = (inside_since if inside_since is not None else k) if inside else None
        if stop_when_settled and inside_since is not None and k - inside_since >= hold_steps:
            break
        if keep_states:
            states.append(m)
        r = nmpc.solve(m, (p_ref, R_ref))
        if keep_results:
            results.append(r)
        rec["st"].append(r.solve_time_s)
        rec["ct"].append(r.solve_cpu_time_s)
        rec["it"].append(r.iterations)
        rec["status"].append(r.status)
        rec["fb"].append(r.fallback)
        rec["uv"].append(u_violation(H, omega_max, qdot_max, r.u, r.qdot))
        plant.step(r.u, r.qdot, tau)
        m = measure(k + 1)
    # the final run of steps inside both thresholds
    e_p, e_r = np.asarray(rec["e_p"]), np.asarray(rec["e_r"])
    first = settling_index(within_thresholds(e_p, e_r))
    settled = None
    if first is not None and (len(e_p) - 1 - first >= hold_steps or not stop_when_settled):
        settled = first * tau
    return ClosedLoopResult(
        scenario=scenario.id, backend=nmpc.backend.name, tau_s=tau, t_s=np.asarray(rec["t"]),
        position_error_m=e_p, orientation_error=e_r, p_world_ee=np.asarray(rec["p"]),
        manipulability=np.asarray(rec["m"]), solve_time_s=np.asarray(rec["st"]),
        solve_cpu_time_s=np.asarray(rec["ct"]), iterations=np.asarray(rec["it"]),
        status=np.asarray(rec["status"], int), fallback=list(rec["fb"]), u_violation=np.asarray(rec["uv"]),
        joint_violation_rad=np.asarray(rec["jv"]), box_violation_m=np.asarray(rec["bv"]), settled_at_s=settled,
        hold_s=hold_s, t_max_s=t_max_s, wall_time_s=time.perf_counter() - t_wall, results=results,
        states=states)
