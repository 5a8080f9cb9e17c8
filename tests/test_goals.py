"""Goal sets (mmpc.tools.goals) and their benchmark through the stack (mmpc.tools.bench_goals)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mmpc.errors import ConfigError
from mmpc.model.pose import is_rotation, rot_zyx
from mmpc.model.robot import cached_robot
from mmpc.model.scenarios import load_scenarios
from mmpc.tools.goals import MAX_XY_FROM_START_M, Goal, GoalSet, goal_box_m, goal_file, random_rotation, sample_goal

SHIPPED = goal_file(1)


def test_random_rotations_are_rotations_and_uniform():
    rng = np.random.default_rng(0)
    Rs = np.array([random_rotation(rng) for _ in range(4000)])
    assert all(is_rotation(R) for R in Rs[:50])
    # Haar measure: E[R] = 0, and the angle's cosine has mean -1/2 ... (tr R = 1 + 2 cos angle, E[tr R] = 0)
    assert np.abs(Rs.mean(axis=0)).max() < 0.05
    # the tool axis (third column) uniform on the sphere: each third of z in [-1, 1] gets a third of the samples
    z = Rs[:, 2, 2]
    counts = np.histogram(z, bins=[-1, -1 / 3, 1 / 3, 1])[0] / len(z)
    assert np.allclose(counts, 1 / 3, atol=0.03)


def test_sampled_goals_lie_in_the_backed_off_box_near_their_start():
    rng = np.random.default_rng(3)
    starts = load_scenarios()
    lo, hi = goal_box_m()
    assert np.allclose(lo, [-2.987, -2.987, 0.42]) and np.allclose(hi, [2.987, 2.987, 1.423])
    for _ in range(200):
        sid, p, zyx = sample_goal(rng, starts, (lo, hi))
        assert sid in starts and np.all(p >= lo) and np.all(p <= hi)
        assert np.linalg.norm(p[:2] - starts[sid].p_init[:2]) <= MAX_XY_FROM_START_M
        assert zyx.shape == (3,)


def test_goal_files_round_trip_and_bad_ones_are_refused(tmp_path):
    gs = GoalSet("paper", [Goal(1, 3, (0.1, 0.2, 0.8), (0.0, 1.0, 0.5), True, True, {"seeds": 2})], {"seed": 9})
    path = gs.write(tmp_path / "g.yaml", "a header")
    assert path.read_text().startswith("# a header\n")
    back = GoalSet.load(path)
    assert back.variant == "paper" and back.goals == gs.goals and back.info["seed"] == 9
    for text, needle in [("goals: []\n", "non-empty list 'goals'"),
                         ("goals: [{id: 1, start_scenario: 9, p_world_m: [0, 0, 1], zyx_rad: [0, 0, 0]}]\n", "start_scenario"),
                         ("goals: [{id: 1, start_scenario: 1, p_world_m: [0, 1], zyx_rad: [0, 0, 0]}]\n", "p_world_m"),
                         ("variant: tall\ngoals: [{id: 1, start_scenario: 1, p_world_m: [0, 0, 1], zyx_rad: [0, 0, 0]}]\n", "variant")]:
        bad = tmp_path / "bad.yaml"
        bad.write_text(text)
        with pytest.raises(ConfigError, match=needle):
            GoalSet.load(bad)


@pytest.mark.parametrize("variant", ["paper", "pedestal"])
def test_the_shipped_set_holds_50_contact_free_goals_whose_stored_poses_check_out(variant):
    from mmpc.plant.contacts import ContactChecker

    gs = GoalSet.load(goal_file(1, variant))
    assert gs.variant == variant and len(gs.goals) >= 50
    assert all(g.contact_free for g in gs.goals)
    lo, hi = goal_box_m()
    robot = cached_robot(variant)
    checker = ContactChecker.standalone(variant)
    try:
        for g in gs.goals:
            p = np.array(g.p_world_m)
            assert np.all(p >= lo - 1e-9) and np.all(p <= hi + 1e-9)
            pose = g.reach
            pw, Rw = robot.fk_world_ee(pose["base_pose"], pose["q"])   # stored to 1e-6: errors of that order
            assert np.linalg.norm(pw - p) < 1e-4, g.id
            assert 3 - np.trace(Rw @ rot_zyx(*g.zyx_rad).T) < 1e-8, g.id
            assert robot.manipulability(pose["q"]) >= 2e-6 * (1 - 1e-3)
            checker.set_configuration(pose["q"], base_pose=pose["base_pose"])
            assert checker.contacts(tol_m=0.0) == [], g.id
    finally:
        checker.close()


def test_judge_against_goal_measures_the_goal_not_the_logs_reference():
    from mmpc.tools.bench_goals import judge_against_goal
    from mmpc.tools.report import RunLog

    n = 50
    t = np.linspace(0.0, 10.0, n)
    p_goal = np.array([0.5, -0.2, 0.9])
    p = p_goal + np.outer(np.exp(-t), [0.1, 0.0, 0.0])          # settles onto the goal
    R = np.tile(np.eye(3), (n, 1, 1))
    run = RunLog("r", Path("r.mcap"), t, p, R, np.tile([0.0, 0.0, 0.5], (n, 1)), np.tile(np.eye(3), (n, 1, 1)),
                 t, np.zeros(n), np.zeros(n, int), np.zeros(n, int), np.zeros(n, bool), None, None, False)
    s = judge_against_goal(run, p_goal, np.eye(3))
    assert s.converged and s.final_position_error_m < 1e-3 and s.reference_source == "goal"
    assert 4.6 < s.settling_time_s < 4.9          # 0.1 e^-t <= 1e-3 from t = ln 100 = 4.61 s, on this grid 4.69 s
    assert not judge_against_goal(run, p_goal, rot_zyx(0.0, 0.1, 0.0)).converged


#: Goals of the shipped set for CI: three that converge well inside the time limit on the merged
#: stack (39 to 55 s simulated; README "Goal sets"), from three different starts, the tool sideways
#: or down. The whole set is the benchmark (``mmpc bench --goals``), not a test.
CI_GOALS = (2, 5, 7)


@pytest.mark.slow
def test_a_handful_of_goals_of_the_set_converge_through_the_stack_without_contact(tmp_path):
    """Judged on the plant's ground truth in the log (not the planner's feedback): the true
    end-effector error at the goal, the plant's violation count, and the ground-truth path put
    into the exact shapes (``path_contacts``, which sees a contact: the test above)."""
    from mmpc.tools.bench_goals import run_goals

    gs = GoalSet.load(SHIPPED)
    results = run_goals(gs, tmp_path, only=list(CI_GOALS))
    assert [r.goal_id for r in results] == list(CI_GOALS)
    for r in results:
        assert r.error is None, r.error
        assert r.kind == "converged", r.why()
        assert r.converged and r.final_position_error_m < 1e-3 and r.final_orientation_error < 1e-5, r.why()
        assert r.violations == 0, r.violations_detail
        assert r.contact_samples == 0, r.deepest_contact
        assert r.planner is not None and r.planner.solves > 0
    assert (tmp_path / "goals.md").read_text().count("| yes |") == len(CI_GOALS)


def test_only_selects_goals_by_id_and_refuses_unknown_ones():
    from mmpc.tools.bench_goals import select_goals

    goals = GoalSet.load(SHIPPED).goals
    assert [g.id for g in select_goals(goals, only=[7, 2, 5])] == [2, 5, 7]        # the file's order
    assert [g.id for g in select_goals(goals, limit=2, only=[7, 2, 5])] == [2, 5]
    assert [g.id for g in select_goals(goals, limit=3)] == [1, 2, 3]
    with pytest.raises(ConfigError, match="no goal with id 999"):
        select_goals(goals, only=[2, 999])


def _synthesize_path(path, q_rows, base_pose, dt_s=0.1):
    """A log with the plant's ground-truth base pose and joint states only, one sample a row of ``q_rows``."""
    import math

    from mmpc.logger.recorder import McapRecorder, RunInfo
    from mmpc.msgs import codec
    from test_report_summary import T0_NS, Pub, _pose_stamped

    x, y, yaw = base_pose
    names = list(cached_robot("paper").arm_joint_names)
    with McapRecorder(path, RunInfo(robot="mm0", seed=1)) as rec:
        base, joints = Pub(rec, "ground_truth/base_pose", 1), Pub(rec, "joint_states", 2)
        for k, q in enumerate(q_rows):
            stamp_ns, log_ns = T0_NS + int(round(k * dt_s * 1e9)), 1_000 + 1_000_000 * k
            base.send(_pose_stamped(stamp_ns, (x, y, 0.127), (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))), log_ns)
            joints.send(codec.new("sensor_msgs/msg/JointState", header=codec.header(stamp_ns), name=names,
                                  position=[float(v) for v in q], velocity=[0.0] * 7, effort=[0.0] * 7), log_ns + 1)


def test_path_contacts_sees_the_arm_in_the_chassis_from_the_log_alone(tmp_path):
    """The CI goal test's contact check can fail: a log whose ground truth folds the upper arm into
    the chassis (the plant test's posture: shoulder forward, elbow folded) is counted, sample by sample."""
    from mmpc.tools.bench_goals import path_contacts

    start = load_scenarios()[1]
    q_clear = np.asarray(start.initial_q, float)
    q_in = q_clear.copy()
    q_in[1], q_in[3] = 1.8, 2.4                       # wam_link3 inside base_link (tests/test_plant_contacts.py)
    _synthesize_path(tmp_path / "p.mcap", [q_clear] * 6 + [q_in] * 4 + [q_clear] * 2, start.initial_base_pose)
    checked, touching, deepest = path_contacts(tmp_path / "p.mcap")
    assert (checked, touching) == (12, 4)
    assert deepest.startswith("base_link/wam_link3 ") and float(deepest.split()[1]) > 50.0, deepest
    _synthesize_path(tmp_path / "clear.mcap", [q_clear] * 5, start.initial_base_pose)
    assert path_contacts(tmp_path / "clear.mcap") == (5, 0, "")


def test_closing_measures_the_halving_time_of_the_last_stretch():
    from mmpc.tools.bench_goals import closing

    t = np.arange(0.0, 180.0, 0.1)
    assert closing(t, 0.05 * 2.0 ** (-t / 25.0)) == pytest.approx(25.0, rel=1e-6)   # a slow exponential approach
    flat = np.r_[0.05 * 2.0 ** (-t[t < 100] / 10.0), np.full(np.count_nonzero(t >= 100), 0.05 * 2.0 ** -10)]
    assert closing(t, flat) is None                                                   # stopped closing at 100 s
    assert closing(t, 0.01 + 1e-4 * t) is None                                        # moving away
    assert closing(t[:100], 0.05 * 2.0 ** (-t[:100] / 25.0)) is None                  # shorter than the window


def test_each_run_gets_one_outcome_from_its_evidence():
    from mmpc.tools.bench_goals import FAILURE_KINDS, GoalRun, PlannerRecord, table_text

    def run(gid, **kw):
        base = dict(converged=False, violations=0, contact_samples=0, planner=PlannerRecord(solves=100, failed=0))
        return GoalRun(gid, 3, [0.0, 0.0, 1.0], [0.0, 0.0, 0.0], f"goal_{gid}.mcap", **{**base, **kw})

    runs = [run(1, converged=True), run(2, converged=True, contact_samples=3, deepest_contact="base_link/wam_link3 9.0 mm"),
            run(3, planner=PlannerRecord(solves=100, failed=95)), run(4, events=["gave_up t=60s reason=at rest"]),
            run(5, events=["stuck t=30s", "recovered t=35s"], halving_s=40.0),
            run(6, events=["stuck t=30s"]), run(7), run(8, error="goal_8.mcap: no log"),
            run(9, halving_s=30.0, final_position_error_m=4e-3)]
    runs.append(run(10, converged=True, violations=2, violations_detail={"violation.manipulability.episodes": 2.0,
                                                                         "violation.manipulability.worst_det": 7.8e-07}))
    kinds = [r.kind for r in runs]
    assert kinds == ["converged", "contact", "frozen", "gave up", "slow", "stuck", "stalled", "error", "slow", "violation"]
    assert set(kinds) <= set(FAILURE_KINDS)
    text = table_text(runs)
    assert "3 of 10 goals converged" in text                                   # converged counts the truth
    assert "- goal 10 (from scenario 3): **violation**" in text
    assert "plant violations: manipulability 2 (worst 7.8e-07 det beyond its bound)" in text
    assert "- goal 1 " not in text and "- goal 2 (from scenario 3): **contact**" in text
    assert "e_p halving every 40 s over the last 30 s," in text                 # no final error: no estimate
    assert "e_p halving every 30 s over the last 30 s (at that rate within 1 mm about 60 s later)" in text   # 4 mm: 2 halvings
    assert "By outcome: error 1, contact 1, violation 1, frozen 1, gave up 1, stuck 1, slow 2, stalled 1" in text


def test_recheck_keeps_the_ocps_margin_and_can_say_no():
    """The study again on stored goals, at the OCP's margin (the shipped sets' filter) and at one no
    pose can keep (0.3 m off the chassis with the tool low and beside it)."""
    from mmpc.tools.goals import ocp_margin_m, recheck, shipped_nmpc_config

    assert ocp_margin_m() == shipped_nmpc_config().collision_self_margin_m > 0
    gs = GoalSet.load(SHIPPED)
    low = next(g for g in gs.goals if g.p_world_m[2] < 0.5)              # a goal near the floor
    one = GoalSet(gs.variant, [low], gs.info, gs.path)
    ((g, found, _),) = recheck(one, seeds=5)
    assert g.id == low.id and found
    ((_, found, seeds),) = recheck(one, margin_m=0.3, seeds=2)
    assert not found and seeds == 2


def test_end_constraints_name_the_limits_and_rows_a_run_ended_on():
    from mmpc.tools.bench_goals import end_constraints

    robot = cached_robot("paper")
    q = np.asarray(load_scenarios()[4].initial_q, float)
    assert end_constraints(q) == []                                     # a Table 1 start: nothing active
    q_lim = q.copy()
    q_lim[5] = robot.q_lower[5]
    assert end_constraints(q_lim)[0] == f"q6 at its lower limit {robot.q_lower[5]:+.3f}"
    q_in = q.copy()
    q_in[1], q_in[3] = 1.8, 2.4                                         # the upper arm into the chassis
    assert any(a.startswith("base_link/wam_link3#") and "on its row" in a for a in end_constraints(q_in))
