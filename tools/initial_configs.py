"""Finds, once, the initial configuration of each Table 1 scenario and stores it.

    python -m mmpc.tools.initial_configs                 # both variants
    python -m mmpc.tools.initial_configs --variant paper --check

The paper gives only the initial end-effector pose [x, y, 1.42, 0, 0, 0] (tool orientation
the identity). Every start has base yaw 0 and the tool level, so one arm posture serves all
eight: the IK (CasADi + IPOPT on the symbolic kinematics of the URDF) finds q with
p_base_ee_z = 1.42 - base height and R_base_ee = I, inside the joint limits, in the WAM's
sagittal plane (q1 = q3 = q5 = q7 = 0: elbow bent, wrist pitched back), maximising
log det(J J^T) over the remaining one-parameter family (several starts, the best kept).
The base then goes under it: (x_b, y_b) = (x, y) - (p_base_ee_x, p_base_ee_y).
In the paper's geometry the posture is near the arm's reach (straight up would be 1.4199 m)
and nearly singular (det(J J^T) ~ 5e-6): the NMPC's singularity threshold must sit below it.

Writes launch_configs/scenarios/table1.yaml (paper) and table1_pedestal.yaml (pedestal).
"""
from __future__ import annotations

import argparse
import math
import sys

import casadi as ca
import numpy as np
import yaml

from mmpc.model.pose import rot_zyx
from mmpc.model.robot import RobotModel, cached_robot
from mmpc.model.scenarios import format_angle, load_scenarios, scenario_file
from mmpc.model.symbolic import symbolic_kinematics
from mmpc.model.variants import VARIANTS

PI = math.pi

# The paper's Table 1: initial end-effector pose and reference pose, [x, y, z, a, b, c] with
# R = Rz(a) Ry(b) Rx(c) ("Z-Y-X Euler angles").
TABLE_1: dict[int, tuple[tuple[float, ...], tuple[float, ...]]] = {
    1: ((2, 0, 1.42, 0, 0, 0), (0, 0, 0.5, PI, 0, 0)),
    2: ((2, 2, 1.42, 0, 0, 0), (0, 0, 0.5, PI / 2, 0, 0)),
    3: ((0, 2, 1.42, 0, 0, 0), (0, 0, 0.5, 0, PI / 2, 0)),
    4: ((-2, 2, 1.42, 0, 0, 0), (0, 0, 0.5, 0, PI, 0)),
    5: ((-2, 0, 1.42, 0, 0, 0), (0, 0, 0.5, 0, 0, PI / 2)),
    6: ((-2, -2, 1.42, 0, 0, 0), (0, 0, 0.5, 0, 0, PI)),
    7: ((0, -2, 1.42, 0, 0, 0), (0, 0, 0.5, 0, 0, 0)),
    8: ((2, -2, 1.42, 0, 0, 0), (0, 0, 0.5, PI, 0, 0)),
}
START_Z_M = 1.42
SAGITTAL_FIXED = (0, 2, 4, 6)     # q1, q3, q5, q7 held at zero
IK_STARTS = ([0, 0.3, 0, 0.6, 0, -0.9, 0], [0, -0.3, 0, 0.6, 0, -0.3, 0],
             [0, -0.1, 0, 0.3, 0, -0.2, 0], [0, 0.5, 0, 1.0, 0, -1.5, 0], [0, -1.0, 0, 1.5, 0, -0.5, 0])


def level_tool_posture(robot: RobotModel, variant: str, z_world_m: float = START_Z_M) -> np.ndarray:
    """q (7) with the tool level (R_base_ee = I) at height z_world_m, max det(J J^T), sagittal."""
    kin = symbolic_kinematics(variant)
    free = [i for i in range(7) if i not in SAGITTAL_FIXED]          # q2, q4, q6
    x = ca.SX.sym("q_free", len(free))
    q = ca.vertcat(*[x[free.index(i)] if i in free else 0 for i in range(7)])
    p, R = kin.fk_base_ee_fn(q)
    # in the sagittal plane R = Ry(pitch): R = I is R[2, 0] = 0 (sin pitch) with R[0, 0] > 0
    g = ca.vertcat(p[2] - (z_world_m - robot.base_height_m), R[2, 0], R[0, 0])
    lbg, ubg = [0, 0, 0.5], [0, 0, 2]
    lbx, ubx = robot.q_lower[free], robot.q_upper[free]
    solver = ca.nlpsol("ik", "ipopt", {"x": x, "f": -ca.log(kin.manipulability_fn(q)), "g": g},
                       {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-12,
                        "ipopt.constr_viol_tol": 1e-14, "ipopt.sb": "yes"})
    best, best_m = None, -1.0
    for q0 in IK_STARTS:
        sol = solver(x0=np.clip(np.asarray(q0, float)[free], lbx, ubx), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        qs = np.zeros(7)
        qs[free] = np.array(sol["x"]).reshape(-1)
        p_num, R_num = robot.fk_base_ee(qs)   # judge the result, not the solver's status
        if abs(p_num[2] + robot.base_height_m - z_world_m) > 1e-12 or np.abs(R_num - np.eye(3)).max() > 1e-12:
            continue
        m = robot.manipulability(qs)
        if m > best_m:
            best, best_m = qs, m
    if best is None:
        raise RuntimeError(f"initial_configs: no level-tool posture at z = {z_world_m} m for variant {variant!r}")
    return best


def scenario_table(variant: str) -> dict:
    """The YAML document for ``variant``."""
    robot = cached_robot(variant)
    q = level_tool_posture(robot, variant)
    p_base_ee, _ = robot.fk_base_ee(q)
    m = robot.manipulability(q)
    table = {}
    for sid, (init, ref) in TABLE_1.items():
        # rounded to 1e-15 m: drops the 1e-20 m of round-off in p_base_ee_y (cos(pi/2) != 0 in floats)
        base = [round(float(init[0] - p_base_ee[0]), 15) + 0.0, round(float(init[1] - p_base_ee[1]), 15) + 0.0, 0.0]
        table[sid] = {
            "initial_ee_pose_zyx": [float(v) for v in init[:3]] + [format_angle(float(v)) for v in init[3:]],
            "reference_pose_zyx": [float(v) for v in ref[:3]] + [format_angle(float(v)) for v in ref[3:]],
            "initial_base_pose": base,
            "initial_q": [float(v) for v in q],
            "initial_manipulability": float(f"{m:.6g}"),
        }
    return {"robot_variant": variant, "scenarios": table}


HEADER = """\
# The paper's Table 1 with the stored start of each scenario, robot variant {variant!r}.
# Generated by `python -m mmpc.tools.initial_configs`: do not edit by hand.
# Poses [x_m, y_m, z_m, a, b, c], world frame, R = Rz(a) Ry(b) Rx(c) (the paper's Z-Y-X Euler angles).
# Angles that are rational multiples of pi are written as exact expressions (pi, pi/2, -pi/4, 2*pi/3);
# other numbers are YAML floats with enough digits to round-trip (exact doubles).
# initial_base_pose [x_m, y_m, yaw_rad]; initial_q [rad] found once by IK: tool level, base yaw 0,
# sagittal posture (q1 = q3 = q5 = q7 = 0) of maximum det(J J^T) at z = 1.42 m.
# initial_manipulability = det(J J^T) at initial_q (6x7 geometric Jacobian), for information.
"""


def render(doc: dict) -> str:
    class _Dumper(yaml.SafeDumper):
        pass

    def _flow_list(dumper, data):
        return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True)

    def _float(dumper, data):
        return dumper.represent_scalar("tag:yaml.org,2002:float", repr(float(data)))

    _Dumper.add_representer(list, _flow_list)
    _Dumper.add_representer(float, _float)
    return HEADER.format(variant=doc["robot_variant"]) + yaml.dump(doc, Dumper=_Dumper, sort_keys=False, width=200)


def check(variant: str) -> list[str]:
    """Problems with the stored file of ``variant`` (empty when it reproduces Table 1)."""
    robot = cached_robot(variant)
    problems = []
    for sid, s in load_scenarios(variant=variant).items():
        p, R = robot.fk_world_ee(s.initial_base_pose, s.initial_q)
        err = max(np.abs(p - s.p_init).max(), np.abs(R - rot_zyx(*s.initial_ee_pose_zyx[3:])).max())
        if err > 1e-9 or not robot.within_limits(s.initial_q):
            problems.append(f"scenario {sid}: pose error {err:.2e}, within limits {robot.within_limits(s.initial_q)}")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mmpc.tools.initial_configs", description=__doc__.split("\n")[0])
    parser.add_argument("--variant", choices=VARIANTS, action="append", help="default: all variants")
    parser.add_argument("--check", action="store_true", help="only check the stored files against the URDF")
    args = parser.parse_args(argv)
    rc = 0
    for variant in args.variant or VARIANTS:
        path = scenario_file(variant)
        if not args.check:
            doc = scenario_table(variant)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(render(doc))
            s1 = doc["scenarios"][1]
            print(f"{variant}: wrote {path}\n  initial_q = {np.round(s1['initial_q'], 6).tolist()}\n"
                  f"  det(J J^T) = {s1['initial_manipulability']:.4g} (same posture for all eight scenarios)")
        problems = check(variant)
        for line in problems:
            print(f"{path}: {line}", file=sys.stderr)
        rc |= bool(problems)
    return rc


if __name__ == "__main__":
    sys.exit(main())
