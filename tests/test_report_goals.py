"""The report judges the goals the planner pursued (``goal/active``), each on its own samples.

Synthesized logs (closed forms, no stack): a custom first goal that is not the launch scenario's,
a mid-run goal change, a rejected reference that must not count. The expected numbers are
computed here from the synthesized series.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mmpc.logger.recorder import McapRecorder, RunInfo
from mmpc.tools.report import events_per_goal, load_run, summarize
from mmpc.tools.scenarios import ScenarioRun, table_text
from test_report_summary import T0_NS, Pub, _pose_stamped, _quat_z

DT_S = 0.1


def _events(text):
    from mmpc.msgs import codec

    return codec.new("std_msgs/msg/String", data=text)


def synthesize_goals(path, goals, p0, *, tau_conv_s=1.0, n_per_goal=120, rejected_reference=None):
    """The end effector converges exponentially to each goal in turn (goal k from sample k * n_per_goal);
    the planner announces each on goal/active and events; returns [(t, e_p, E)] per goal (own goal)."""
    extra = {"scenario": "custom",  # the launch scenario says Table 1's scenario 3: not what was pursued
             "scenario_json": json.dumps({"id": 3, "reference_pose_zyx": [0.0, 1.0, 0.9, 0.0, 0.0, 0.0]})}
    truth = []
    with McapRecorder(path, RunInfo(robot="mm0", seed=1, extra=extra)) as rec:
        ee, active, ev, ref = (Pub(rec, "ground_truth/ee_pose", 1), Pub(rec, "goal/active", 2),
                               Pub(rec, "events", 3), Pub(rec, "reference", 4))
        log_ns = 1_000
        p_from, phi_from = np.asarray(p0, float), 0.0
        for k, (p_goal, phi_goal) in enumerate(goals):
            log_ns += 1000
            if k == 1 and rejected_reference is not None:  # a user's reference the planner refused
                ref.send(_pose_stamped(T0_NS, rejected_reference, _quat_z(0.0)), log_ns)
                ev.send(_events("goal_rejected reference rejected: z=1.6 m not in [0.4, 1.43]"), log_ns + 1)
            if k:
                ref.send(_pose_stamped(T0_NS, p_goal, _quat_z(phi_goal)), log_ns + 2)
            active.send(_pose_stamped(T0_NS, p_goal, _quat_z(phi_goal)), log_ns + 3)
            ev.send(_events(f"goal p=[..] m goal={k}"), log_ns + 4)
            rows = []
            for j in range(n_per_goal):
                t = (k * n_per_goal + j) * DT_S
                s = math.exp(-(j * DT_S) / tau_conv_s)
                p = np.asarray(p_goal) + (p_from - np.asarray(p_goal)) * s
                phi = phi_goal + (phi_from - phi_goal) * s
                log_ns += 1_000_000
                ee.send(_pose_stamped(T0_NS + int(round(t * 1e9)), p, _quat_z(phi)), log_ns)
                rows.append((t, float(np.linalg.norm(p - np.asarray(p_goal))), 2.0 - 2.0 * math.cos(phi - phi_goal)))
                if j == n_per_goal // 2:
                    ev.send(_events(f"converged t={t:.3f}s goal={k}"), log_ns + 1)
            truth.append(rows)
            p_from, phi_from = p, phi
    return truth


def _expected(rows, start_s, pos_tol=1e-3, ori_tol=1e-5):
    settle = None
    for t, ep, E in rows:
        ok = ep <= pos_tol and E <= ori_tol
        settle = (settle if settle is not None else t) if ok else None
    return settle - start_s if settle is not None else None


def test_two_goals_are_judged_each_against_its_own(tmp_path):
    goals = [((0.12, 0.988, 0.893), 0.4), ((1.0, -0.5, 1.1), -0.6)]
    truth = synthesize_goals(tmp_path / "two.mcap", goals, p0=(0.0, 0.0, 1.4), rejected_reference=(0.0, 0.0, 1.6))
    run = load_run(tmp_path / "two.mcap")
    assert run.reference_source == "goal/active"
    s = summarize(run)
    assert len(s.goals) == 2
    for k, (g, rows) in enumerate(zip(s.goals, truth)):
        start = 0.0 if k == 0 else rows[0][0]
        assert g["index"] == k and g["start_s"] == pytest.approx(start)
        assert g["p_world_m"] == pytest.approx(list(goals[k][0]))
        assert g["zyx_rad"][0] == pytest.approx(goals[k][1])
        assert g["converged"] and g["outcome"] == "yes"
        assert g["final_position_error_m"] == pytest.approx(rows[-1][1], abs=1e-12)
        assert g["final_orientation_error"] == pytest.approx(rows[-1][2], abs=1e-12)
        assert g["settling_time_s"] == pytest.approx(_expected(rows, start), abs=1e-9)
    # the run's own figures: the goal in force at the end
    assert s.converged and s.final_position_error_m == pytest.approx(truth[1][-1][1], abs=1e-12)
    # the scenarios table: one row a goal
    r = ScenarioRun("two", "two.yaml", "two.mcap", "two.log", "lockstep", 1, exit_code=0, wall_s=1.0,
                    stop="time limit", summary=__import__("dataclasses").asdict(s))
    text = table_text([r])
    assert "| two goal 0 " in text and "| two goal 1 " in text and r.converged


def test_a_custom_first_goal_is_judged_not_the_scenario_reference(tmp_path):
    goals = [((0.12, 0.988, 0.893), 0.4)]
    truth = synthesize_goals(tmp_path / "custom.mcap", goals, p0=(0.0, 0.0, 1.4))
    s = summarize(load_run(tmp_path / "custom.mcap"))
    assert s.converged and len(s.goals) == 1
    assert s.final_position_error_m == pytest.approx(truth[0][-1][1], abs=1e-12)  # not ~1 m from scenario 3's


def test_a_goal_replaced_before_it_converged_is_superseded(tmp_path):
    goals = [((0.12, 0.988, 0.893), 0.4), ((1.0, -0.5, 1.1), -0.6)]
    synthesize_goals(tmp_path / "early.mcap", goals, p0=(0.0, 0.0, 1.4), tau_conv_s=10.0, n_per_goal=60)
    s = summarize(load_run(tmp_path / "early.mcap"))
    assert [g["outcome"] for g in s.goals] == ["superseded", "no"]
    assert not s.converged


def test_the_same_goal_announced_again_is_one_goal(tmp_path):
    goals = [((0.12, 0.988, 0.893), 0.4), ((0.12, 0.988, 0.893), 0.4)]  # e.g. a restarted planner's
    synthesize_goals(tmp_path / "again.mcap", goals, p0=(0.0, 0.0, 1.4))
    s = summarize(load_run(tmp_path / "again.mcap"))
    assert len(s.goals) == 1 and s.converged


def test_events_are_split_per_goal():
    ev = ["recording x", "goal a goal=0", "stuck t=1", "goal b goal=1", "gave_up t=9"]
    assert events_per_goal(ev, 2) == [["recording x", "goal a goal=0", "stuck t=1"], ["goal b goal=1", "gave_up t=9"]]
    # an older log: the first goal was not announced
    assert events_per_goal(["recording x", "stuck t=1", "goal b", "converged"], 2) == [
        ["recording x", "stuck t=1"], ["goal b", "converged"]]
