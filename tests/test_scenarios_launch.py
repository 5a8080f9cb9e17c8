"""The shipped launch files: each validates, says what the issue asks of it, and is run by some test."""
from __future__ import annotations

import importlib
import inspect
import math
import subprocess

import pytest

from mmpc.config import load_yaml
from mmpc.errors import ConfigError
from mmpc.model.scenarios import load_scenarios
from mmpc.paths import LAUNCH_DIR
from mmpc.runtime.launch_file import load_launch_file
from mmpc.runtime.processes import mmpc_command
from mmpc.tools.scenarios import SCENARIO_IDS, check_shared_settings, requests_for, scenario_file

SHIPPED = sorted(LAUNCH_DIR.glob("*.yaml"))
STACK = {"logger", "planner", "estimator", "plant"}

# every shipped launch file -> the test (module:function) that runs it through the whole stack
EXERCISED_BY = {
    **{f"scenario_{i}.yaml": "test_e2e_scenarios:test_scenario_converges" for i in SCENARIO_IDS},
    "default.yaml": "test_e2e_determinism:test_lockstep_runs_repeat_their_command_stream",
    "realtime.yaml": "test_e2e_realtime:test_realtime_run_meets_every_deadline_and_converges",
    "fast.yaml": "test_e2e_realtime:test_fast_launch_file_converges_in_real_time_at_its_period",
    "common.yaml": "test_e2e_scenarios:test_scenario_converges",  # included by every scenario file
    **{f"obstacles_{k}.yaml": "test_obstacles_e2e:test_obstacle_scenario_avoids_its_obstacles"
       for k in ("table", "pillar", "shelf")},
    "pedestal.yaml": "test_e2e_collisions:test_a_reachable_goal_on_the_real_robot_converges_with_no_contact",
    "two_robots.yaml": "test_e2e_two_robots:test_both_robots_converge_each_judged_on_its_own_ground_truth",
    "track_circle.yaml": "test_e2e_tracking:test_the_circle_is_tracked_and_the_report_says_so",
    "track_line.yaml": "test_e2e_tracking:test_a_trajectory_on_the_topic_is_checked_taken_and_reached",  # its setup; its line: bench
}


def test_the_shipped_files_are_the_expected_ones():
    names = {p.name for p in SHIPPED}
    assert {f"scenario_{i}.yaml" for i in SCENARIO_IDS} | {"common.yaml", "default.yaml"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_file_validates_and_is_exercised(path):
    plan = load_launch_file(path)
    assert {n.kind for n in plan.nodes} == STACK and plan.spec.router.mode == "start"
    check_shared_settings(plan)
    assert _runs(EXERCISED_BY[path.name], path), f"{path.name}: {EXERCISED_BY[path.name]} does not run it"


def _runs(test: str, path) -> bool:
    """Whether the test ``module:function`` runs the launch file: its module names the file, or it
    runs shipped scenario files (``requests_for(...)``) and is parametrized over their ids, and the
    file is one of them, or included by every one it runs (common.yaml), or the same file as one it
    runs but for the scenario id (the sweep of all eight is a benchmark: README)."""
    module, _, func = test.partition(":")
    mod = importlib.import_module(module)
    fn = getattr(mod, func, None)
    if not (callable(fn) and func.startswith("test_")):
        return False
    source = inspect.getsource(mod)
    if f'"{path.name}"' in source:
        return True
    ids = {v for m in getattr(fn, "pytestmark", []) if m.name == "parametrize" and m.args[0] == "scenario_id"
           for v in m.args[1]}
    if "requests_for(" not in source or not ids or not ids <= set(SCENARIO_IDS):
        return False
    run = {r.launch_file for r in requests_for(only=sorted(ids))}
    return (path in run or all(path in load_launch_file(f).files for f in run)
            or any(_same_but_scenario(path, f) for f in run))


def _same_but_scenario(a, b) -> bool:
    """Two launch files that differ only in their ``scenario`` (and ``description``)."""
    def rest(p):
        return {k: v for k, v in load_yaml(p).items() if k not in ("scenario", "description")}
    return a.name.startswith("scenario_") and rest(a) == rest(b)


def test_the_exercised_by_check_can_fail(tmp_path):
    realtime = LAUNCH_DIR / "realtime.yaml"
    assert _runs(EXERCISED_BY["realtime.yaml"], realtime)
    assert not _runs(EXERCISED_BY["default.yaml"], realtime)           # another file's test
    assert not _runs("test_e2e_realtime:test_no_such_test", realtime)  # no such function
    assert not _runs(EXERCISED_BY["scenario_1.yaml"], LAUNCH_DIR / "pedestal.yaml")  # not a scenario file
    assert _runs(EXERCISED_BY["scenario_2.yaml"], LAUNCH_DIR / "scenario_2.yaml")  # scenario_1's twin
    twin = tmp_path / "scenario_9.yaml"
    twin.write_text((LAUNCH_DIR / "scenario_2.yaml").read_text() + "seed: 3\n")
    assert not _same_but_scenario(twin, LAUNCH_DIR / "scenario_1.yaml")  # more than the id differs
    assert _same_but_scenario(LAUNCH_DIR / "scenario_2.yaml", LAUNCH_DIR / "scenario_1.yaml")


@pytest.mark.parametrize("path", [*SHIPPED, LAUNCH_DIR / "multihost" / "planner.yaml"], ids=lambda p: p.name)
def test_every_shipped_file_restarts_planner_and_estimator_and_ends_when_the_planner_gives_up(path):
    # what the README's fault table promises (planner and estimator SIGKILL rows)
    plan = load_launch_file(path)
    for n in plan.nodes:
        if n.kind in ("planner", "estimator"):
            assert n.entry.restart == "on-failure" and n.entry.max_restarts >= 1, (path.name, n.name)
    assert {"converged", "gave_up"} <= set(plan.stop_events), path.name


@pytest.mark.parametrize("scenario_id", SCENARIO_IDS)
def test_scenario_files_start_where_table1_says(scenario_id):
    plan = load_launch_file(scenario_file(scenario_id))
    table = load_scenarios()[scenario_id]
    s = plan.scenario
    assert s["id"] == scenario_id
    assert s["initial_base_pose"] == list(table.initial_base_pose) and s["initial_q"] == list(table.initial_q)
    assert s["reference_pose_zyx"] == list(table.reference_pose_zyx)
    assert plan.spec.timing == "lockstep" and plan.stop_events == ["converged", "gave_up"]
    assert plan.files == [LAUNCH_DIR / "common.yaml", scenario_file(scenario_id)]   # shared, not copied
    plant = next(n for n in plan.nodes if n.kind == "plant")
    assert plant.params["stop_after_s"] == 180.0


def test_default_is_scenario_1():
    default, one = load_launch_file(LAUNCH_DIR / "default.yaml"), load_launch_file(scenario_file(1))
    assert default.scenario == one.scenario
    assert [(n.name, n.kind, n.params) for n in default.nodes] == [(n.name, n.kind, n.params) for n in one.nodes]
    assert (default.spec.timing, default.spec.seed) == (one.spec.timing, one.spec.seed)


def test_realtime_file_differs_from_scenario_1_only_in_timing():
    rt, one = load_launch_file(LAUNCH_DIR / "realtime.yaml"), load_launch_file(scenario_file(1))
    assert rt.spec.timing == "realtime" and one.spec.timing == "lockstep"
    assert [(n.name, n.params) for n in rt.nodes] == [(n.name, n.params) for n in one.nodes]


def test_the_plant_follows_the_nmpc_settings_written_once_in_common(tmp_path):
    """Editing the anchored value in common.yaml changes the planner's and the plant's alike."""
    text = (LAUNCH_DIR / "common.yaml").read_text()
    for anchor, old, new in (("&tau_s", "0.15", "0.3"), ("&eps_manipulability", "1.0e-6", "2.0e-7")):
        line = f"{anchor} {old}"
        assert text.count(line) == 1, f"common.yaml: expected one '{line}'"
        text = text.replace(line, f"{anchor} {new}")
    (tmp_path / "common.yaml").write_text(text)
    (tmp_path / "s.yaml").write_text((scenario_file(4)).read_text())
    plan = load_launch_file(tmp_path / "s.yaml")
    params = {n.kind: n.params for n in plan.nodes}
    assert params["planner"]["nmpc"]["tau_s"] == params["plant"]["tau_s"] == 0.3
    assert params["planner"]["nmpc"]["eps_manipulability"] == params["plant"]["manipulability_min"] == 2.0e-7
    box = params["planner"]["nmpc"]["ee_box_upper_m"]
    assert params["plant"]["ee_box_upper_m"] == box and math.isclose(box[2], 1.43)
    assert params["plant"]["noise"] == params["estimator"]["noise"] and params["plant"]["noise"]["fix_position_std_m"] == 1e-3
    check_shared_settings(plan)


@pytest.mark.parametrize("override, other", [
    ("nodes.planner.params.nmpc.tau_s=0.1", "planner"),
    ("nodes.plant.params.ee_box_lower_m=[-3, -3, 0.3]", "planner"),
    ("nodes.planner.params.nmpc.eps_manipulability=1e-7", "planner"),
    ("nodes.estimator.params.noise.fix_position_std_m=0.01", "estimator"),
])
def test_a_graph_whose_nodes_disagree_on_a_shared_setting_is_refused(override, other):
    from mmpc import config

    # every launch checks it: load_launch_file (mmpc launch, --check, mmpc scenarios) refuses the graph
    with pytest.raises(ConfigError, match=rf"scenario_2\.yaml: key 'nodes\.plant\.params\.\w+': expected the {other}'s"):
        load_launch_file(scenario_file(2), overrides=config.parse_set([override]))


def test_launch_check_and_graph_from_the_command_line():
    out = subprocess.run(mmpc_command("launch", str(LAUNCH_DIR / "default.yaml"), "--print-graph"),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "(includes common.yaml, scenario_1.yaml)" in out.stdout
    for line in ("timing lockstep, seed 1, scenario 1", "plant      type plant", "/cmd "):
        assert line in out.stdout
