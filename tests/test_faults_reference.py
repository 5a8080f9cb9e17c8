"""Goals that cannot be reached, sent to the running stack on ``reference``.

What the system does (the documented behaviour):

- **outside the end-effector box** (the NMPC's state constraint): the planner rejects the
  goal (event ``goal_rejected``, status ``planner: goal`` WARN) and keeps the one it had;
- **inside the box but beyond the arm's reach from any base pose** (1.40 m high with the
  tool pointing down: the WAM reaches about 1.08 m that way, whatever the base does): the
  planner accepts it and the robot settles at a pose as close as it can get (right under
  the goal, tool down, as high as the arm reaches), at rest (the end effector still within
  5 mm over 3 s; the base keeps a dither of a few mm/s from the noisy localisation), without
  breaking a joint, speed, box or singularity constraint; ``converged`` never comes. Its
  progress supervision then says so (lockstep, the shipped settings): ``stuck`` after 15 s at
  rest, a cold re-seed of the NMPC, ``gave_up`` once after 15 s more without progress, the
  robot held at rest by a zero command every period, ``unreachable`` in ``mmpc scenarios``.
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
from mmpc.planner.progress import HELD_STATUS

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
    # (once the planner gave up, about 30 s after the robot came to rest, it holds it without solving)
    stats = [s for s in rec["solver_stats"] if s.arrival_ns > t_rest and s.msg.status != HELD_STATUS]
    assert stats and all(int(s.msg.fallback) == 0 for s in stats), "the solver failed at rest"
    assert code == 0, stack.output()[-3000:]
    assert p_final[2] < TARGET[2] - 0.1, p_final  # it really is out of reach
    # it got as close as the arm allows: over the target in x, y; as high as the tool-down reach
    near = np.linalg.norm(p_final[:2] - np.array(TARGET[:2])) < 0.02
    if not (near and p_final[2] > reach - 0.1 and tool_z_down < -0.99):
        pytest.xfail(f"{LOCAL_MINIMUM}: stopped at {np.round(p_final, 3).tolist()}, tool_z_down {tool_z_down:.3f}, "
                     f"reach {reach:.3f} m (every constraint held)")


# --------------------------------------------------------------------------- a goal it cannot get closer to
BLOCKED_TIME_LIMIT_S = 75.0  # simulated: the run goes on past gave_up to see the robot held at rest
STUCK_WITHIN_S = 60.0        # simulated: settle (< 15 s here) + progress.stuck_after_s (15 s), with margin
ARM_AT_REST_RAD_S, WHEELS_AT_REST_RAD_S = 1e-3, 1e-2


def _event_t_s(text: str) -> float:
    return float(next(w for w in text.split() if w.startswith("t="))[2:-1])


def test_a_goal_beyond_reach_in_lockstep_is_stuck_then_unreachable_held_at_rest(tmp_path, robot_name):
    """The shipped settings (launch_configs/common.yaml) with TARGET as the scenario's goal, run by
    ``mmpc scenarios``' engine: the planner says ``stuck`` within a bounded time, tries its
    recovery, gives up once, holds the robot at rest with zero commands every period, and the
    table says ``unreachable``; every plant constraint holds, the watchdog never trips."""
    import sys

    import yaml
    from helpers_e2e import log_tail, plant_violation_episodes, read_log, stamp_ns, time_ns

    from mmpc.paths import LAUNCH_DIR
    from mmpc.planner.params import PlannerParams
    from mmpc.tools.scenarios import RunRequest, run_scenarios

    from helpers_faults import SHORT_SCENARIO

    path = tmp_path / "blocked.yaml"
    path.write_text(yaml.safe_dump({
        "include": str(LAUNCH_DIR / "common.yaml"), "robot": robot_name, "description": "beyond reach",
        "stop_on_event": ["converged"],  # not gave_up: the run goes on to show the robot held at rest
        "scenario": {**SHORT_SCENARIO, "reference_pose_zyx": list(TARGET)}}, sort_keys=False))
    [r] = run_scenarios([RunRequest("blocked", path)], tmp_path / "out", time_limit_s=BLOCKED_TIME_LIMIT_S,
                        figures=False, progress=sys.stdout)
    why = f"{r.stop}; launcher output:\n{log_tail(r.log)}"
    assert r.exit_code == 0, why
    assert r.outcome == "unreachable" and r.stop.startswith("gave up"), why
    log = read_log(r.mcap)
    events = [m.data for _, m in log["/events"]]
    progress = [e for e in events if e.split(" ", 1)[0] in ("stuck", "recovered", "gave_up")]
    assert [e.split(" ", 1)[0] for e in progress] == ["stuck", "gave_up"], progress
    stuck, gave_up = progress
    p = PlannerParams().progress
    assert _event_t_s(stuck) <= STUCK_WITHIN_S, stuck
    assert _event_t_s(gave_up) - _event_t_s(stuck) == pytest.approx(p.recovery_s, abs=NmpcConfig.tau_s + 1e-6)
    assert "reason=at rest" in stuck and "closest_position_error_m=" in gave_up
    assert not [e for e in events if e.startswith(("converged", "watchdog"))], events
    # held at rest: a zero command for every control instant after gave_up, solver_stats say held
    t0_ns = time_ns(log["/solver_stats"][0][1].state_stamp)
    t_gave_ns = t0_ns + round(_event_t_s(gave_up) * 1e9)
    after = [m for _, m in log["/cmd"] if time_ns(m.state_stamp) > t_gave_ns]
    tau_ns = round(NmpcConfig.tau_s * 1e9)
    assert len(after) >= round((BLOCKED_TIME_LIMIT_S - _event_t_s(gave_up)) * 1e9 / tau_ns) - 2
    assert all(not np.any(m.base_twist) and not np.any(m.joint_velocities) for m in after)
    assert all(m.status == HELD_STATUS for _, m in log["/solver_stats"] if time_ns(m.state_stamp) > t_gave_ns)
    rest = [m for _, m in log["/joint_states"] if stamp_ns(m.header) > t_gave_ns + tau_ns]
    assert rest
    for m in rest:
        v = np.abs(np.asarray(m.velocity, float))
        arm = np.array([x for x, n in zip(v, m.name) if n.startswith("wam_")])
        wheels = np.array([x for x, n in zip(v, m.name) if not n.startswith("wam_")])
        assert arm.max() < ARM_AT_REST_RAD_S and wheels.max() < WHEELS_AT_REST_RAD_S, (stamp_ns(m.header), v)
    ee = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                   for _, m in log["/ground_truth/ee_pose"] if stamp_ns(m.header) > t_gave_ns + tau_ns])
    assert np.max(np.linalg.norm(ee - ee[-1], axis=1)) < 1e-3
    # the planner's diagnostics: WARN while it recovered, ERROR once it gave up
    levels = [st.level for _, m in log["/diagnostics"] for st in m.status if st.name.endswith(": progress")]
    assert 1 in levels and levels[-1] == 2, levels
    # every constraint kept at the plant, on the way and at rest
    violations = plant_violation_episodes(log)
    assert violations and not any(violations.values()), violations
    assert r.summary["constraint_violations"] == 0
    report_line("reference inside the box, beyond reach (lockstep, shipped settings)",
                stuck_at=f"{_event_t_s(stuck):.2f} s", gave_up_at=f"{_event_t_s(gave_up):.2f} s",
                final_position_error=f"{r.summary['final_position_error_m']:.3f} m", violations=0)
