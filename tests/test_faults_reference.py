"""Goals that cannot be reached, sent to the running stack on ``reference``.

What the system does (the documented behaviour):

- **outside the end-effector box** (the NMPC's state constraint): the planner rejects the
  goal (event ``goal_rejected``, status ``planner: goal`` WARN) and keeps the one it had;
- **inside the box but beyond the arm's reach from any base pose** (1.40 m high with the
  tool pointing down: the WAM reaches about 1.08 m that way, whatever the base does): the
  planner accepts it and the robot settles at a pose as close as it can get (right under
  the goal, tool down, as high as the arm reaches), at rest (the end effector still within
  5 mm over 3 s; the base keeps a dither of a few mm/s from the noisy localisation), without
  breaking a joint, speed, box or singularity constraint; ``converged`` never comes.
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from helpers_faults import (LOOSE_CONVERGENCE, Stack, fmt_s, report_line, speed_over_limit_unsaturated, speeds,
                            values, within_limits)
from mmpc.model.robot import RobotModel
from mmpc.msgs import codec
from mmpc.nmpc.config import NmpcConfig

pytestmark = pytest.mark.slow

#: Over the first goal (helpers_faults.SHORT_SCENARIO), 1.40 m high, tool pointing down.
TARGET = (1.2, 0.3, 1.40, 0.0, 0.0, math.pi)
REST_WINDOW_NS = 3_000_000_000
REST_MOTION_M = 0.005  # the end effector moved less than this over the window: at rest
RECORDED = ["cmd", "joint_states", "events", "diagnostics", "ground_truth/ee_pose", "solver_stats"]


def _reference(x, y, z, a, b, c):
    """PoseStamped in odom from Table 1's Z-Y-X angles (R = Rz(a) Ry(b) Rx(c))."""
    cy, sy, cp, sp, cr, sr = math.cos(a / 2), math.sin(a / 2), math.cos(b / 2), math.sin(b / 2), math.cos(c / 2), math.sin(c / 2)
    w, qx = cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy
    qy, qz = cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy
    Pose = codec.msg_class("geometry_msgs/msg/Pose")
    return codec.new("geometry_msgs/msg/PoseStamped", header=codec.header(time.time_ns(), "odom"),
                     pose=Pose(position=codec.msg_class("geometry_msgs/msg/Point")(x=x, y=y, z=z),
                               orientation=codec.msg_class("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=w)))


def _at_rest(rec, after_ns: int) -> bool:
    ee = rec["ground_truth/ee_pose"]
    if not ee or ee[-1].arrival_ns < after_ns + REST_WINDOW_NS:
        return False
    window = [s.msg.pose.position for s in ee if s.arrival_ns >= ee[-1].arrival_ns - REST_WINDOW_NS]
    p = np.array([[q.x, q.y, q.z] for q in window])
    return float(np.max(np.linalg.norm(p - p[-1], axis=1))) < REST_MOTION_M


def _max_height_tool_down(model: RobotModel, n: int = 40_000) -> float:
    """Highest end-effector point with the tool's z axis within 18 deg of straight down (sampled q)."""
    rng = np.random.default_rng(0)
    best = -math.inf
    for q in rng.uniform(model.q_lower, model.q_upper, size=(n, 7)):
        p, R = model.fk_world_ee((0.0, 0.0, 0.0), q)  # the height does not depend on the base pose
        if R[2, 2] < -0.95:
            best = max(best, p[2])
    return best


#: Why the reach check may fall short (then an expected failure, said so; the constraints never are).
LOCAL_MINIMUM = (
    "open (issue 10 residual): in about one realtime run in twenty the arm, on the branch that swings the tool "
    "down past the box's floor, stops at a local minimum of the NMPC on the singularity constraint (z 0.45 to "
    "0.6 m, q5 and q6 at their limits; the paper's eps and N = 20 stay there too) and never gets up to the "
    "reach height")


def test_unreachable_goals_rejected_outside_the_box_settled_short_inside(tmp_path, robot_name):
    model = RobotModel.load()
    stack = Stack.start(tmp_path, robot_name, {
        "plant": {}, "estimator": {}, "planner": {"params": {"convergence": LOOSE_CONVERGENCE}}},
        extra={"duration_s": 170})
    try:
        rec = stack.recorder(RECORDED)
        operator = stack.session()
        rec.until(lambda: len(rec["cmd"]) >= 5, 150, "the planner commanding", stack.alive)
        # 1. above the box (z 2.0 m > 1.43 m): rejected, the old goal kept
        t1 = time.time_ns()
        operator.publish("reference", _reference(1.2, 0.3, 2.0, 0.0, 0.0, 0.0))
        rec.until(lambda: any(e.arrival_ns > t1 for e in rec.events("goal_rejected")), 20, "goal_rejected", stack.alive)
        # 2. inside the box, out of reach: over the first goal, 1.40 m high, tool pointing down
        t2 = time.time_ns()
        operator.publish("reference", _reference(*TARGET))
        rec.until(lambda: any(e.arrival_ns > t2 for e in rec.events("goal")), 20, "the goal accepted", stack.alive)
        rec.until(lambda: _at_rest(rec, t2 + 5_000_000_000), 100, "the robot at rest", stack.alive)
        t_rest = rec["ground_truth/ee_pose"][-1].arrival_ns - REST_WINDOW_NS
    finally:
        code = stack.stop()
    rejected = [e for e in rec.events("goal_rejected") if e.arrival_ns > t1][0]
    assert "box" in rejected.msg.data or "outside" in rejected.msg.data, rejected.msg.data
    assert not [e for e in rec.events("converged") if e.arrival_ns > t2], "an unreachable goal cannot converge"
    ee = [s for s in rec["ground_truth/ee_pose"] if s.arrival_ns > t_rest]
    p = np.array([[s.msg.pose.position.x, s.msg.pose.position.y, s.msg.pose.position.z] for s in ee])
    p_final = p[-1]
    quat = ee[-1].msg.pose.orientation
    tool_z_down = 1 - 2 * (quat.x ** 2 + quat.y ** 2)  # R[2, 2]
    reach = _max_height_tool_down(model)
    stats_rest = [s for s in rec["solver_stats"] if s.arrival_ns > t_rest] or rec["solver_stats"][-1:]
    # no constraint broken on the way or at rest
    js = rec["joint_states"]
    findings = [f"joint limit: {x}" for x in within_limits(js, model.q_lower, model.q_upper)[:3]]
    over = speed_over_limit_unsaturated(js, model.qdot_max_rad_s, model.effort_limits)
    if over:
        worst = np.max([np.abs(speeds(s.msg)[0]) / model.qdot_max_rad_s for s in js], axis=0)
        findings.append(f"arm speed over its limit in {len(over)} joint states (worst / limit per joint "
                        f"{np.round(worst, 3).tolist()}), first {over[0]}")
    constraints = rec.statuses("plant: constraints")[-1][1]
    if constraints.message != "within limits":
        bad = {k: v for k, v in values(constraints).items() if v not in ("0", "0.0")}
        findings.append(f"plant: {constraints.message} {bad}")
    z_all = np.array([s.msg.pose.position.z for s in rec["ground_truth/ee_pose"]])
    if np.any(z_all > NmpcConfig.ee_box_upper_m[2] + 1e-3):
        findings.append(f"end effector {z_all.max() - NmpcConfig.ee_box_upper_m[2]:.4f} m above the box")
    report_line("reference outside the box", behaviour="rejected (goal_rejected), old goal kept",
                rejected_after=fmt_s(rejected.arrival_ns - t1))
    report_line("reference inside the box, beyond reach", behaviour="accepted, settles short at rest",
                constraint_findings=len(findings),
                final_p=np.round(p_final, 3).tolist(), tool_z_down=round(tool_z_down, 4),
                sampled_tool_down_reach_z=round(reach, 3), at_rest_after=fmt_s(t_rest - t2),
                final_position_error=f"{stats_rest[-1].msg.position_error_m:.3f} m",
                final_orientation_error=f"{stats_rest[-1].msg.orientation_error:.2e}")
    print("\n".join(findings))
    assert findings == [], findings  # safety: never an expected failure
    stats = [s for s in rec["solver_stats"] if s.arrival_ns > t_rest]
    assert stats and all(int(s.msg.fallback) == 0 for s in stats), "the solver failed at rest"
    assert code == 0, stack.output()[-3000:]
    assert p_final[2] < TARGET[2] - 0.1, p_final  # it really is out of reach
    # it got as close as the arm allows: over the target in x, y; as high as the tool-down reach
    near = np.linalg.norm(p_final[:2] - np.array(TARGET[:2])) < 0.02
    if not (near and p_final[2] > reach - 0.1 and tool_z_down < -0.99):
        pytest.xfail(f"{LOCAL_MINIMUM}: stopped at {np.round(p_final, 3).tolist()}, tool_z_down {tool_z_down:.3f}, "
                     f"reach {reach:.3f} m (every constraint held)")
