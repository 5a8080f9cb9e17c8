"""``mmpc scenarios`` without running the stack: arguments, validation before any run, the table."""
from __future__ import annotations

import subprocess

import pytest

from mmpc.errors import ConfigError
from mmpc.paths import LAUNCH_DIR
from mmpc.runtime.processes import mmpc_command
from mmpc.tools.scenarios import (PAPER, ScenarioRun, _stop_reason, parse_only, requests_for, results_json,
                                  scenario_file, table_text)


def test_only_parses_lists_and_ranges():
    assert parse_only("1,3") == [1, 3]
    assert parse_only("5-8, 2") == [5, 6, 7, 8, 2]
    assert parse_only("3,3,1-3") == [3, 1, 2]
    for bad, why in (("9", "not in Table 1"), ("0-2", "not in Table 1"), ("a", "expected scenario ids"), ("", "expected")):
        with pytest.raises(ConfigError, match=why):
            parse_only(bad)


def test_requests_default_to_the_eight_shipped_files():
    reqs = requests_for()
    assert [r.name for r in reqs] == [f"scenario_{i}" for i in range(1, 9)]
    assert all(r.launch_file == scenario_file(i) and r.launch_file.is_file() for i, r in enumerate(reqs, 1))
    assert [r.name for r in requests_for(only=[4, 2])] == ["scenario_4", "scenario_2"]
    assert [r.name for r in requests_for(files=[LAUNCH_DIR / "default.yaml"])] == ["default"]
    # a launch file with --only: once a scenario, its scenario key set for that run alone
    reqs = requests_for(files=[LAUNCH_DIR / "pedestal.yaml"], only=[3, 5])
    assert [(r.name, r.sets) for r in reqs] == [("pedestal_3", ("scenario=3",)), ("pedestal_5", ("scenario=5",))]
    with pytest.raises(ConfigError, match="same log"):
        requests_for(files=[LAUNCH_DIR / "default.yaml", LAUNCH_DIR / "scenarios" / "default.yaml"])


def test_stop_reason_from_the_recorded_events():
    assert _stop_reason(["recording x.mcap", "goal p=..", "converged t=64.050s position_error_m=0.0004"], 0) \
        == "converged t=64.050s"
    assert _stop_reason(["recording x.mcap", "finished t=180.000s"], 0) == "time limit"
    assert _stop_reason(["recording x.mcap"], 1) == "exit 1"
    assert _stop_reason(["stuck t=15.000s position_error_m=0.1 orientation_error=0 goal=0 reason=at rest",
                         "gave_up t=30.000s position_error_m=0.1 orientation_error=0 goal=0 reason=x"], 0) \
        == "gave up t=30.000s"


def _run(name: str, **summary) -> ScenarioRun:
    base = dict(converged=True, settling_time_s=41.6, final_position_error_m=3.6e-4, final_orientation_error=2.4e-8,
                solves=298, solve_time_mean_s=0.003, solve_time_max_s=0.0308, solve_time_std_s=0.0032,
                deadline_misses=0, constraint_violations=0, messages_lost=0)
    base.update(summary)
    return ScenarioRun(name, f"{name}.yaml", f"{name}.mcap", f"{name}.log", "lockstep", 1, exit_code=0, wall_s=23.4,
                       stop="converged t=44.250s", summary=base)


def test_the_table_has_a_row_a_run_and_the_papers_row():
    runs = [_run("scenario_2"), _run("scenario_7", converged=False, settling_time_s=None, final_position_error_m=2e-3,
                                     constraint_violations=2, messages_lost=5),
            ScenarioRun("scenario_3", "s3.yaml", "s3.mcap", "s3.log", "lockstep", 1, exit_code=1, wall_s=3.0,
                        stop="exit 1", error="no log written (see s3.log)")]
    text = table_text(runs)
    rows = [line for line in text.splitlines() if line.startswith("| ")]
    assert len(rows) == 1 + 3 + 1  # header, runs, paper
    cells = lambda row: [c.strip() for c in row.strip("|").split("|")]  # noqa: E731
    s2, s7, s3, paper = (cells(r) for r in rows[1:])
    assert s2[:7] == ["scenario_2", "lockstep", "yes", "41.6", "0.360", "2.4e-08", "3.0"]
    assert s2[7:12] == ["30.8", "3.2", "0", "0", "converged t=44.250s"]
    assert s7[2:5] == ["no", "n/a", "2.000"] and s7[10] == "2"
    assert s3[2] == "no" and s3[11] == "exit 1" and "no log written" in text
    assert paper[0] == "paper (Sec. 4)" and paper[6:9] == [f"{PAPER.solve_time_mean_ms:g}", "130", "23.9"]
    assert "1 of 3 converged" in text and "scenario_7: 5" in text
    js = results_json(runs)
    assert js["converged"] == 1 and [r["converged"] for r in js["runs"]] == [True, False, False]


def test_a_run_the_planner_gave_up_on_says_unreachable_not_a_bare_no():
    runs = [_run("blocked", converged=False, settling_time_s=None, final_position_error_m=0.08,
                 planner_outcome="unreachable", planner_outcome_detail="t=30.000s ... reason=at rest 80.0 mm"),
            _run("late", converged=False, settling_time_s=None, planner_outcome="stuck",
                 planner_outcome_detail="t=170.000s ... reason=every solve failing")]
    runs[0].stop = "gave up t=30.000s"
    text = table_text(runs)
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines() if line.startswith("| ")]
    assert rows[1][2] == "unreachable" and rows[1][11] == "gave up t=30.000s" and rows[2][2] == "stuck"
    assert "blocked: unreachable: t=30.000s ... reason=at rest 80.0 mm" in text
    js = results_json(runs)
    assert [r["outcome"] for r in js["runs"]] == ["unreachable", "stuck"] and js["converged"] == 0


def _cli(*args, cwd=None):
    return subprocess.run(mmpc_command("scenarios", *args), capture_output=True, text=True, timeout=120, cwd=cwd)


def test_bad_arguments_exit_2_with_one_line_before_anything_runs(tmp_path):
    out = tmp_path / "out"
    r = _cli("--only", "9", "--out", str(out))
    assert r.returncode == 2 and "scenario 9 is not in Table 1" in r.stderr and not out.exists()
    r = _cli("--only", "0", str(LAUNCH_DIR / "pedestal.yaml"), "--out", str(out))
    assert r.returncode == 2 and "scenario 0 is not in Table 1" in r.stderr and not out.exists()
    r = _cli("--time-limit-s", "0", "--out", str(out))
    assert r.returncode == 2 and "--time-limit-s" in r.stderr and not out.exists()


@pytest.mark.parametrize("body, message", [
    ("include: {common}\nscenario: 2\nnodez: {{}}\n", "unknown key"),
    ("include: {common}\nscenario: 2\nnodes: {{estimator: {{params: {{noise: {{fix_position_std_m: 0.01}}}}}}}}\n",
     "expected the estimator's"),
    ("include: {common}\nscenario: 2\nnodes: {{logger: {{enabled: false}}, planner: {{after: []}}, "
     "estimator: {{after: []}}, plant: {{after: [planner]}}}}\n", "expected a logger and a plant"),
])
def test_an_invalid_launch_file_is_refused_before_any_run(tmp_path, body, message):
    bad = tmp_path / "bad.yaml"
    bad.write_text(body.format(common=LAUNCH_DIR / "common.yaml"))
    out = tmp_path / "out"
    r = _cli(str(bad), "--out", str(out))
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1 and not out.exists()


def test_help_names_every_option():
    r = _cli("--help")
    assert r.returncode == 0
    for opt in ("--only", "--mode", "--out", "--json", "--time-limit-s", "--seed", "--set"):
        assert opt in r.stdout


def test_a_file_of_two_robots_gets_its_own_instances_overridden(tmp_path):
    from mmpc.paths import LAUNCH_DIR
    from mmpc.tools.scenarios import RunRequest, _overrides

    sets = _overrides(RunRequest("two", LAUNCH_DIR / "two_robots.yaml"), tmp_path, mode=None, seed=None,
                      time_limit_s=60.0, wall_limit_s=None, port=1234, extra=[])
    assert "nodes.plant0.params.stop_after_s=60.0" in sets and "nodes.plant1.params.stop_after_s=60.0" in sets
    assert not any(s.startswith("nodes.plant.") for s in sets)
    assert any(s.startswith("nodes.logger.params.out=") and "two.mcap" in s for s in sets)
