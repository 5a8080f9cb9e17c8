"""``mmpc fk``: the end-effector pose and the manipulability of a configuration.

    mmpc fk --q 0 -0.1736 0 0.4575 0 -0.2839 0 [--base x_m y_m yaw_rad] [--variant paper|pedestal] [--json]

Prints the tool frame (ee_link) in the world: position, rotation matrix, Z-Y-X angles
(R = Rz(a) Ry(b) Rx(c)), quaternion (x, y, z, w), and det(J J^T). Bad input (wrong count,
non-numbers, NaN/inf) is a one-line error on stderr and exit code 2.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import NoReturn

import numpy as np

from mmpc.errors import ModelError
from mmpc.model.variants import DEFAULT_VARIANT, VARIANTS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--q", nargs="+", required=True, metavar="Q", help="the 7 arm joint angles (rad)")
    parser.add_argument("--base", nargs="+", default=["0", "0", "0"], metavar="B",
                        help="base pose x_m y_m yaw_rad (default 0 0 0)")
    parser.add_argument("--variant", choices=VARIANTS, default=DEFAULT_VARIANT, help="robot variant (URDF)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")

    def one_line_error(message: str) -> NoReturn:  # argparse's default prints the usage first
        print(f"{parser.prog}: error: {message}", file=sys.stderr)
        sys.exit(2)

    parser.error = one_line_error  # type: ignore[method-assign]


def _numbers(values: list[str], n: int, flag: str) -> np.ndarray:
    if len(values) != n:
        raise ModelError(f"{flag}: expected {n} numbers, got {len(values)}")
    out = []
    for v in values:
        try:
            x = float(v)
        except ValueError:
            raise ModelError(f"{flag}: expected a number, got {v!r}") from None
        if not math.isfinite(x):
            raise ModelError(f"{flag}: expected a finite number, got {v!r}")
        out.append(x)
    return np.array(out)


def fk_report(variant: str, q: np.ndarray, base_pose: np.ndarray) -> dict:
    """Everything ``mmpc fk`` prints, as plain Python values."""
    from mmpc.model.pose import quat_from_rot, zyx_from_rot
    from mmpc.model.robot import RobotModel

    robot = RobotModel.load(variant)
    p, R = robot.fk_world_ee(base_pose, q)
    outside = [f"{name} ({q[i]:.6g} not in [{robot.q_lower[i]:.6g}, {robot.q_upper[i]:.6g}])"
               for i, name in enumerate(robot.arm_joint_names)
               if not robot.q_lower[i] <= q[i] <= robot.q_upper[i]]
    return {
        "variant": variant, "urdf": str(robot.urdf_path),
        "q_rad": q.tolist(), "base_pose": base_pose.tolist(),
        "p_world_ee_m": p.tolist(), "R_world_ee": R.tolist(),
        "zyx_rad": zyx_from_rot(R).tolist(), "quat_xyzw": quat_from_rot(R).tolist(),
        "manipulability": robot.manipulability(q), "outside_limits": outside,
    }


def run(args: argparse.Namespace) -> int:
    q = _numbers(args.q, 7, "--q")
    base = _numbers(args.base, 3, "--base")
    rep = fk_report(args.variant, q, base)
    if args.json:
        print(json.dumps(rep))
        return 0
    fmt = lambda v: "  ".join(f"{round(x, 6) + 0.0: .6f}" for x in v)  # noqa: E731 (+0.0: no "-0.000000")
    print(f"variant          {rep['variant']}  ({rep['urdf']})")
    print(f"q [rad]          {fmt(q)}")
    print(f"base x y yaw     {fmt(base)}")
    print(f"p_world_ee [m]   {fmt(rep['p_world_ee_m'])}")
    print("R_world_ee       " + "\n                 ".join(fmt(row) for row in rep["R_world_ee"]))
    print(f"zyx a b c [rad]  {fmt(rep['zyx_rad'])}   (R = Rz(a) Ry(b) Rx(c))")
    print(f"quat x y z w     {fmt(rep['quat_xyzw'])}")
    print(f"det(J J^T)       {rep['manipulability']:.6g}")
    if rep["outside_limits"]:
        print("outside limits   " + ", ".join(rep["outside_limits"]))
    return 0
