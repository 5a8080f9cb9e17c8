"""``mmpc report`` on short synthesized logs: figures written, table numbers match the log.

The expected numbers are computed here from the synthesized series (closed forms and the
``statistics`` module), not by the report's code.
"""
from __future__ import annotations

import json
import math
import statistics

import numpy as np
import pytest

from mmpc.cli import main as mmpc_main
from mmpc.logger.recorder import McapRecorder, RunInfo
from mmpc.msgs import codec, topics
from mmpc.paths import URDF_DIR

ROBOT = "mm0"
DT_S = 0.1  # ground-truth period
TAU_S = 0.15  # planner period
T0_NS = 5_000_000_000  # first ground-truth stamp (sim time)


def _quat_z(phi):
    return (0.0, 0.0, math.sin(phi / 2), math.cos(phi / 2))


def _pose_stamped(stamp_ns, p, q):
    P = codec.msg_class("geometry_msgs/msg/Point")
    Q = codec.msg_class("geometry_msgs/msg/Quaternion")
    pose = codec.msg_class("geometry_msgs/msg/Pose")(position=P(x=p[0], y=p[1], z=p[2]), orientation=Q(x=q[0], y=q[1], z=q[2], w=q[3]))
    return codec.new("geometry_msgs/msg/PoseStamped", header=codec.header(stamp_ns, "odom"), pose=pose)


class Pub:
    """One synthetic publisher: keeps its sequence numbers; ``skip`` makes a gap."""

    def __init__(self, rec, name, gid_byte):
        self.rec, self.key, self.gid, self.seq = rec, topics.key(name, ROBOT), bytes([gid_byte]) * 16, 0
        self.enc = codec.encoding_for(topics.topic(name).type)

    def send(self, msg, log_ns, skip=0):
        self.seq += 1 + skip
        att = codec.Attachment(self.seq, log_ns, self.gid).to_bytes()
        self.rec.record(self.key, self.enc, att, codec.encode(msg), log_ns)


def _constraints_status(values):
    kv = codec.msg_class("diagnostic_msgs/msg/KeyValue")
    st = codec.msg_class("diagnostic_msgs/msg/DiagnosticStatus")(
        level=1, name="plant: constraints", message="violated", hardware_id="mm0",
        values=[kv(key=k, value=str(v)) for k, v in values.items()])
    other = codec.msg_class("diagnostic_msgs/msg/DiagnosticStatus")(level=0, name="plant: drives", message="ok",
                                                                     hardware_id="mm0", values=[])
    return codec.new("diagnostic_msgs/msg/DiagnosticArray", status=[other, st])


def synthesize(path, *, scenario, p0, p_ref, phi_ref, tau_conv_s, n, rng, plant_diagnostics=None,
               publish_reference=True):
    """A run whose end-effector converges exponentially to the reference; returns the truth.

    ``plant_diagnostics``: cumulative constraint values the plant reports (its last report counts)."""
    urdf = (URDF_DIR / "mmpc.urdf").read_text()
    extra = {"scenario": scenario}
    if not publish_reference:  # what the launcher records: the scenario with its reference
        extra["scenario_json"] = json.dumps({"id": 9, "reference_pose_zyx": [*p_ref, phi_ref, 0.0, 0.0]})
    run = RunInfo(robot=ROBOT, seed=1, urdf_path="urdf/mmpc.urdf", urdf_text=urdf, extra=extra)
    truth = {"t": [], "e_p": [], "E": [], "solve": [], "misses": 0, "fallbacks": 0, "lost": 0, "violations": 0}
    with McapRecorder(path, run) as rec:
        ee, ref = Pub(rec, "ground_truth/ee_pose", 1), Pub(rec, "reference", 2)
        stats, joints = Pub(rec, "solver_stats", 3), Pub(rec, "joint_states", 4)
        diag = Pub(rec, "diagnostics", 5)
        log_ns = 1_000
        if publish_reference:
            ref.send(_pose_stamped(T0_NS, p_ref, _quat_z(phi_ref)), log_ns)
        next_solve_s = 0.0
        misses = 0
        for k in range(n):
            t = k * DT_S
            s = math.exp(-t / tau_conv_s)
            p = np.asarray(p_ref) + (np.asarray(p0) - np.asarray(p_ref)) * s
            phi = phi_ref * (1 - s)
            log_ns += 1_000_000
            skip = 1 if k in (7, 30) else 0  # two samples "lost" on the wire
            ee.send(_pose_stamped(T0_NS + int(round(t * 1e9)), p, _quat_z(phi)), log_ns, skip=skip)
            truth["lost"] += skip
            truth["t"].append(t)
            truth["e_p"].append(float(np.linalg.norm(p - np.asarray(p_ref))))
            truth["E"].append(2.0 - 2.0 * math.cos(phi - phi_ref))  # 3 - tr(Rz(a) Rz(b)^T) = 2 - 2 cos(a - b)
            # joint states: a speed violation at k = 11, a position violation at k = 12 and 13
            q = [0.1] * 7
            v = [0.2] * 7
            if k == 11:
                v[2] = 0.5 + 0.01  # wam_j3 over its 0.5 rad/s
            if k in (12, 13):
                q[3] = -0.9 - 0.01  # wam_j4 below -0.9 rad
            v[4] = 0.5 + 0.5e-3  # within LIMIT_TOL: not a violation
            names = [f"wam_j{i}" for i in range(1, 8)]
            joints.send(codec.new("sensor_msgs/msg/JointState", header=codec.header(T0_NS + int(t * 1e9)),
                                  name=names, position=q, velocity=v, effort=[0.0] * 7), log_ns + 1)
            truth["violations"] += k in (11, 12, 13)
            if t + 1e-9 >= next_solve_s:
                solve_s = float(rng.uniform(0.02, 0.12))
                miss = solve_s > 0.1
                misses += miss
                fb = 1 if miss else 0
                truth["solve"].append(solve_s)
                truth["fallbacks"] += fb
                stats.send(codec.new("mmpc_msgs/msg/SolverStats", header=codec.header(T0_NS + int(t * 1e9)),
                                     solve_time_s=solve_s, deadline_misses=misses, fallback=fb,
                                     position_error_m=truth["e_p"][-1], orientation_error=truth["E"][-1],
                                     converged=truth["e_p"][-1] < 0.01), log_ns + 2)
                next_solve_s += TAU_S
            if plant_diagnostics is not None and k in (n // 2, n - 1):  # cumulative: the last one counts
                scale = 0.5 if k == n // 2 else 1.0
                diag.send(_constraints_status({key: v * scale for key, v in plant_diagnostics.items()}), log_ns + 3)
        truth["misses"] = misses
    return truth


def expected_settling(truth, pos_tol, ori_tol):
    t_settle = None
    for t, ep, E in zip(truth["t"], truth["e_p"], truth["E"]):
        ok = ep <= pos_tol and E <= ori_tol
        if ok and t_settle is None:
            t_settle = t
        elif not ok:
            t_settle = None
    return t_settle


PLANT_VIOLATIONS = {"violation.joint_speed.steps": 40, "violation.joint_speed.episodes": 4,
                    "violation.ee_box.steps": 10, "violation.ee_box.episodes": 2,
                    "violation.joint_position.steps": 0, "violation.joint_position.episodes": 0}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    rng = np.random.default_rng(3)
    truths = {
        "s1": synthesize(d / "s1.mcap", scenario="s1", p0=(2, 0, 1.42), p_ref=(0, 0, 0.5), phi_ref=math.pi,
                         tau_conv_s=2.0, n=200, rng=rng, plant_diagnostics=PLANT_VIOLATIONS),
        "s5": synthesize(d / "s5.mcap", scenario="s5", p0=(-2, 0, 1.42), p_ref=(0, 0, 0.5), phi_ref=math.pi / 2,
                         tau_conv_s=8.0, n=150, rng=rng),  # too slow: not converged at the end
    }
    out = d / "out"
    assert mmpc_main(["report", str(d / "s1.mcap"), str(d / "s5.mcap"), "--out", str(out)]) == 0
    return out, truths


def test_figures_are_written(report):
    out, _ = report
    for name in ("ee_path.png", "position_error.png", "orientation_error.png", "solve_time.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000, name


def test_table_matches_the_log(report):
    out, truths = report
    table = json.loads((out / "summary.json").read_text())
    rows = {r["name"]: r for r in table["runs"]}
    assert set(rows) == {"s1", "s5"}
    pos_tol, ori_tol = table["pos_tol_m"], table["ori_tol"]
    for name, truth in truths.items():
        row = rows[name]
        t_settle = expected_settling(truth, pos_tol, ori_tol)
        assert row["converged"] == (t_settle is not None)
        assert row["settling_time_s"] == pytest.approx(t_settle, abs=1e-6) if t_settle is not None else row["settling_time_s"] is None
        assert row["final_position_error_m"] == pytest.approx(truth["e_p"][-1], abs=1e-9)
        assert row["final_orientation_error"] == pytest.approx(truth["E"][-1], abs=1e-9)
        assert row["duration_s"] == pytest.approx(truth["t"][-1], abs=1e-6)
        assert row["solves"] == len(truth["solve"])
        assert row["solve_time_mean_s"] == pytest.approx(statistics.fmean(truth["solve"]), rel=1e-12)
        assert row["solve_time_max_s"] == pytest.approx(max(truth["solve"]), rel=1e-12)
        assert row["solve_time_std_s"] == pytest.approx(statistics.pstdev(truth["solve"]), rel=1e-9)
        assert row["deadline_misses"] == truth["misses"] and row["fallbacks"] == truth["fallbacks"]
        if name == "s1":  # the plant's own count (its last constraints status): 4 + 2 + 0 episodes
            assert row["violations_source"] == "plant diagnostics" and row["constraint_violations"] == 6
            assert row["violations_detail"] == {k: float(v) for k, v in PLANT_VIOLATIONS.items()}
        else:  # no plant diagnostics: joint_states against the recorded URDF's limits
            assert row["violations_source"] == "joint_states vs URDF"
            assert row["constraint_violations"] == truth["violations"] == 3
            assert row["violations_detail"] == {"position": 2.0, "speed": 1.0}
        assert row["messages_lost"] == truth["lost"] == 2 and not row["messages_lost_partial"]
    assert rows["s1"]["converged"] and not rows["s5"]["converged"]
    md = (out / "summary.md").read_text()
    assert "| s1 | yes |" in md and "| s5 | no |" in md
    assert f"{statistics.fmean(truths['s1']['solve']) * 1e3:.1f}" in md


def test_missing_ground_truth_is_a_one_line_error(tmp_path, capsys):
    with McapRecorder(tmp_path / "empty.mcap"):
        pass
    assert mmpc_main(["report", str(tmp_path / "empty.mcap"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "ground_truth/ee_pose" in err and err.count("\n") == 1


def test_reference_falls_back_to_the_launch_scenario(tmp_path):
    from mmpc.tools.report import load_run, summarize

    truth = synthesize(tmp_path / "noref.mcap", scenario="s9", p0=(0, -2, 1.42), p_ref=(0, 0, 0.5),
                       phi_ref=math.pi / 3, tau_conv_s=3.0, n=60, rng=np.random.default_rng(5), publish_reference=False)
    row = summarize(load_run(tmp_path / "noref.mcap"))
    assert row.reference_source == "launch scenario"
    assert row.final_position_error_m == pytest.approx(truth["e_p"][-1], abs=1e-9)
    assert row.final_orientation_error == pytest.approx(truth["E"][-1], abs=1e-9)


def test_contacts_at_the_plant_are_in_the_violations_column_of_both_tables(tmp_path):
    """A log whose plant saw the upper arm in the chassis: the count, its contacts apart, and
    each pair's worst depth, in ``mmpc report``'s summary and in ``mmpc scenarios``' table."""
    from dataclasses import asdict

    from mmpc.tools.report import load_run, summarize
    from mmpc.tools.scenarios import ScenarioRun, table_text

    diagnostics = {**PLANT_VIOLATIONS,   # 4 + 2 + 0 episodes, then 3 contact episodes in two pairs
                   "violation.contact.steps": 120, "violation.contact.time_s": 0.5,
                   "violation.contact.episodes": 3, "violation.contact.worst_m": 0.0987,
                   "base_link/wam_link3": 98.7, "wam_link7/floor": 2.5}
    synthesize(tmp_path / "hit.mcap", scenario="hit", p0=(2, 0, 1.42), p_ref=(0, 0, 0.5), phi_ref=0.0,
               tau_conv_s=2.0, n=80, rng=np.random.default_rng(2), plant_diagnostics=diagnostics)
    # the last status counts: its pairs' depths are the full ones (the synthetic log scales the middle one)
    row = summarize(load_run(tmp_path / "hit.mcap"))
    assert row.constraint_violations == 9 and row.contact_episodes == 3
    assert row.contacts_worst_mm == {"base_link/wam_link3": 98.7, "wam_link7/floor": 2.5}
    assert row.violations_detail["violation.contact.worst_m"] == pytest.approx(0.0987)
    out = tmp_path / "out"
    assert mmpc_main(["report", str(tmp_path / "hit.mcap"), "--out", str(out)]) == 0
    md_row = next(line for line in (out / "summary.md").read_text().splitlines() if line.startswith("| hit |"))
    assert [c.strip() for c in md_row.strip("|").split("|")][11] == "9 (3 contact)"
    assert json.loads((out / "summary.json").read_text())["runs"][0]["contacts_worst_mm"]["base_link/wam_link3"] == 98.7
    run = ScenarioRun("hit", "hit.yaml", "hit.mcap", "hit.log", "lockstep", 1, exit_code=0, wall_s=1.0,
                      stop="time limit", summary=asdict(row))
    sc_row = next(line for line in table_text([run]).splitlines() if line.startswith("| hit "))
    assert [c.strip() for c in sc_row.strip("|").split("|")][10] == "9 (3 contact)"
    # a run with no contact shows the bare count (the plant checked: 0 contact episodes)
    clean = {**PLANT_VIOLATIONS, "violation.contact.episodes": 0, "violation.contact.steps": 0}
    synthesize(tmp_path / "clean.mcap", scenario="clean", p0=(2, 0, 1.42), p_ref=(0, 0, 0.5), phi_ref=0.0,
               tau_conv_s=2.0, n=40, rng=np.random.default_rng(2), plant_diagnostics=clean)
    row = summarize(load_run(tmp_path / "clean.mcap"))
    assert row.contact_episodes == 0 and row.contacts_worst_mm == {} and row.constraint_violations == 6


def test_planner_outcome_is_the_progress_supervision_last_word_on_the_goal_in_force():
    from mmpc.tools.report import planner_outcome

    stuck = "stuck t=15.000s position_error_m=0.08 orientation_error=1e-07 goal=0 reason=at rest 80.0 mm"
    gave = "gave_up t=30.000s position_error_m=0.08 orientation_error=1e-07 goal=0 reason=no progress"
    assert planner_outcome(["recording x", "goal p=[..]"]) == (None, "")
    assert planner_outcome([stuck]) == ("stuck", stuck.partition(" ")[2])
    assert planner_outcome([stuck, "recovered t=17.0s ..."]) == (None, "")
    assert planner_outcome([stuck, gave]) == ("unreachable", gave.partition(" ")[2])
    assert planner_outcome([stuck, gave, "goal p=[1, 2, 3] m"]) == (None, "")  # a new goal afterwards
