"""Launch files: includes, validation (one-line errors naming file and key), scenarios, the graph."""
import subprocess

import pytest
import yaml

from mmpc.errors import ConfigError
from mmpc.runtime.launch import graph_text
from mmpc.runtime.launch_file import load_launch_file, start_order
from mmpc.runtime.processes import mmpc_command


def _write(path, doc):
    path.write_text(yaml.safe_dump(doc) if not isinstance(doc, str) else doc)
    return path


@pytest.fixture
def common(tmp_path):
    return _write(tmp_path / "common.yaml", {
        "robot": "mm0", "timing": "lockstep", "seed": 1, "shutdown": {"sigint_timeout_s": 2.0},
        "nodes": {"echo": {"params": {"depth": 50}}, "talker": {"params": {"rate_hz": 20}, "after": ["echo"]}},
    })


def test_include_merges_and_the_top_file_wins(tmp_path, common):
    top = _write(tmp_path / "s1.yaml", {"include": "common.yaml", "seed": 7, "scenario": 1, "stop_on_event": "converged",
                                        "nodes": {"talker": {"params": {"burst": 3}}, "extra": {"node": "misbehave"}}})
    plan = load_launch_file(top)
    assert plan.spec.seed == 7 and plan.spec.timing == "lockstep" and plan.spec.shutdown.sigint_timeout_s == 2.0
    assert plan.spec.shutdown.sigterm_timeout_s == 3.0  # default
    talker = next(n for n in plan.nodes if n.name == "talker")
    assert talker.params["rate_hz"] == 20.0 and talker.params["burst"] == 3 and talker.params["count"] == 0
    assert [n.name for n in plan.nodes] == ["echo", "talker", "extra"]
    assert plan.stop_events == ["converged"] and plan.files == [common.resolve(), top.resolve()]


def test_disabled_nodes_and_params_files(tmp_path, common):
    _write(tmp_path / "fast.yaml", {"rate_hz": 500, "burst": 2})
    top = _write(tmp_path / "s2.yaml", {"include": ["common.yaml"], "nodes": {
        "echo": {"enabled": False}, "talker": {"after": [], "params_files": ["fast.yaml"], "params": {"burst": 9}}}})
    plan = load_launch_file(top)
    assert [n.name for n in plan.nodes] == ["talker"]
    assert plan.nodes[0].params["rate_hz"] == 500.0 and plan.nodes[0].params["burst"] == 9  # params over params_files


def test_scenario_by_id_and_inline(tmp_path):
    plan = load_launch_file(_write(tmp_path / "a.yaml", {"scenario": 3, "nodes": {"echo": {}}}))
    s = plan.scenario
    assert s["id"] == 3 and len(s["initial_q"]) == 7 and len(s["initial_base_pose"]) == 3
    assert s["reference_pose_zyx"][:3] == [0.0, 0.0, 0.5] and abs(s["reference_pose_zyx"][4] - 1.5707963267948966) < 1e-15
    inline = {"initial_base_pose": [1, 2, 0], "initial_q": [0, 0.1, 0, 0.2, 0, 0.3, 0], "reference_pose_zyx": [0, 0, 0.5, "pi", 0, 0]}
    plan = load_launch_file(_write(tmp_path / "b.yaml", {"scenario": inline, "nodes": {"echo": {}}}))
    assert plan.scenario["id"] is None and plan.scenario["reference_pose_zyx"][3] == 3.141592653589793


def test_start_order_follows_after(tmp_path):
    plan = load_launch_file(_write(tmp_path / "a.yaml", {"nodes": {
        "talker": {"after": ["echo"]}, "m": {"node": "misbehave", "after": ["talker"]}, "echo": {}}}))
    assert [n.name for n in start_order(plan)] == ["echo", "talker", "m"]


BAD = [
    ({"nodes": {"echo": {}}, "robto": "x"}, r"top\.yaml: unknown key 'robto' \(expected one of: nodes, description,"),
    ({"seed": 1}, r"top\.yaml: missing key 'nodes' \(expected mapping of a mapping \(NodeEntry\)\)"),
    ({"nodes": {"echo": {}}, "seed": "one"}, r"top\.yaml: key 'seed': expected int, got 'one' \(str\)"),
    ({"nodes": {"echo": {}}, "timing": "fast"}, r"key 'timing': expected one of 'realtime', 'lockstep', got 'fast'"),
    ({"nodes": {"echo": {"restart": "always"}}}, r"key 'nodes\.echo\.restart': expected one of 'never', 'on-failure'"),
    ({"nodes": {"echo": {"param": {}}}}, r"unknown key 'nodes\.echo\.param' \(expected one of: node, params,"),
    ({"nodes": {"x": {"node": "nosuch"}}}, r"key 'nodes\.x\.node': expected a node type, one of plant, .*talker.* \(got 'nosuch'\)"),
    ({"nodes": {"echo": {"params": {"depht": 3}}}}, r"top\.yaml: unknown key 'nodes\.echo\.params\.depht' \(expected one of: depth,"),
    ({"nodes": {"echo": {"params": {"depth": "deep"}}}}, r"key 'nodes\.echo\.params\.depth': expected int, got 'deep'"),
    ({"nodes": {"echo": {"after": ["ghost"]}}}, r"key 'nodes\.echo\.after': expected names of other enabled nodes \(got 'ghost'\)"),
    ({"nodes": {"a": {"node": "echo", "after": ["b"]}, "b": {"node": "echo", "after": ["a"]}}}, r"no cycle of 'after'"),
    ({"nodes": {"echo": {"enabled": False}}}, r"key 'nodes': expected at least one enabled node"),
    ({"nodes": {"echo": {}}, "scenario": 99}, r"key 'scenario': expected one of the ids \[1, 2, 3, 4, 5, 6, 7, 8\]"),
    ({"nodes": {"echo": {}}, "scenario": {"initial_q": [0] * 7}}, r"missing key 'scenario\.initial_base_pose'"),
    ({"nodes": {"echo": {}}, "scenario": {"initial_base_pose": [0, 0], "initial_q": [0] * 7, "reference_pose_zyx": [0] * 6}},
     r"key 'scenario\.initial_base_pose': expected a list of 3 numbers"),
    ({"nodes": {"echo": {}}, "robot": "a/b"}, r"key 'robot': expected a robot name"),
    ({"nodes": {"echo": {}}, "duration_s": 0}, r"key 'duration_s': expected a duration > 0 s"),
    ("nodes: [1, 2\n", r"top\.yaml: line \d+: invalid YAML"),
]


@pytest.mark.parametrize("doc, match", BAD)
def test_invalid_files_give_one_line_errors(tmp_path, doc, match):
    with pytest.raises(ConfigError, match=match) as info:
        load_launch_file(_write(tmp_path / "top.yaml", doc))
    assert "\n" not in str(info.value) and str(tmp_path) in str(info.value)


def test_an_error_in_an_included_file_names_that_file(tmp_path):
    _write(tmp_path / "base.yaml", {"nodes": {"echo": {"params": {"overflow": "spill"}}}})
    with pytest.raises(ConfigError, match=r"base\.yaml: key 'nodes\.echo\.params\.overflow': expected one of 'block'"):
        load_launch_file(_write(tmp_path / "top.yaml", {"include": "base.yaml", "seed": 2}))
    _write(tmp_path / "loop.yaml", {"include": "top.yaml", "nodes": {"echo": {}}})
    _write(tmp_path / "top.yaml", {"include": "loop.yaml"})
    with pytest.raises(ConfigError, match=r"include cycle top\.yaml -> loop\.yaml -> top\.yaml"):
        load_launch_file(tmp_path / "top.yaml")
    with pytest.raises(ConfigError, match=r"key 'include': file 'nope.yaml' not found"):
        load_launch_file(_write(tmp_path / "top.yaml", {"include": "nope.yaml", "nodes": {"echo": {}}}))


def test_the_command_prints_one_line_and_exits_2_before_starting_anything(tmp_path):
    path = _write(tmp_path / "top.yaml", {"nodes": {"echo": {"params": {"depht": 3}}}})
    r = subprocess.run(mmpc_command("launch", str(path)), capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "unknown key 'nodes.echo.params.depht'" in r.stderr
    assert r.stderr.startswith("mmpc launch: error: ")
    r = subprocess.run(mmpc_command("launch", str(tmp_path / "missing.yaml")), capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "launch file not found" in r.stderr


def test_print_graph_and_check(tmp_path, common):
    top = _write(tmp_path / "g.yaml", {"include": "common.yaml", "scenario": 2, "stop_on_event": "echo_done"})
    text = graph_text(load_launch_file(top))
    assert "(includes common.yaml)" in text and "timing lockstep, seed 1, scenario 2" in text
    assert "talker  type talker, required, restart never, after echo" in text
    assert "/bench/ping" in text and "talker* -> echo*" in text and "/joint_states" not in text
    r = subprocess.run(mmpc_command("launch", str(top), "--print-graph"), capture_output=True, text=True, timeout=30)
    assert r.returncode == 0 and r.stdout.strip() == text
    r = subprocess.run(mmpc_command("launch", str(top), "--check", "--set", "seed=5"), capture_output=True, text=True, timeout=30)
    assert r.returncode == 0 and "OK (2 nodes: echo, talker;" in r.stdout and "match msgs/topics.py" in r.stdout


def test_the_launcher_gives_the_logger_the_launch_file_to_record():
    """Issue 8: the run's launch config goes into the log; a plain `mmpc launch` passes it."""
    import json

    from mmpc.paths import LAUNCH_DIR
    from mmpc.runtime.launch import Launcher
    from mmpc.runtime.launch_file import load_launch_file

    plan = load_launch_file(LAUNCH_DIR / "default.yaml")
    launcher = Launcher(plan)
    (logger,) = [n for n in plan.nodes if n.kind == "logger"]
    argv = launcher._node_argv(logger, "tcp/127.0.0.1:7447")
    params = json.loads(argv[argv.index("--params-json") + 1])
    assert params["launch_config"] == str((LAUNCH_DIR / "default.yaml").resolve())
    (planner,) = [n for n in plan.nodes if n.kind == "planner"]
    argv = launcher._node_argv(planner, "tcp/127.0.0.1:7447")
    assert "launch_config" not in json.loads(argv[argv.index("--params-json") + 1])


def test_two_robots_each_node_its_robot_and_scenario():
    from mmpc.paths import LAUNCH_DIR

    plan = load_launch_file(LAUNCH_DIR / "two_robots.yaml")
    by_name = {n.name: n for n in plan.nodes}
    assert plan.robots == ["mm0", "mm1"]
    assert {n: by_name[n].robot for n in ("planner0", "plant0", "planner1", "plant1", "logger")} == {
        "planner0": "mm0", "plant0": "mm0", "planner1": "mm1", "plant1": "mm1", "logger": "mm0"}
    assert by_name["plant0"].scenario["id"] == 3 and by_name["plant1"].scenario["id"] == 5
    assert by_name["planner1"].scenario["reference_pose_zyx"][5] == pytest.approx(1.5707963267948966)
    assert by_name["logger"].params["robots"] == ["mm0", "mm1"] and by_name["logger"].scenario is None
    assert "robot mm1, scenario 5" in graph_text(plan)


def test_a_bad_node_robot_is_one_line_error(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"nodes": {"planner": {"robot": "a/b"}}}))
    with pytest.raises(ConfigError, match=r"nodes.planner.robot"):
        load_launch_file(path)


def test_the_logger_names_topics_by_robot_when_it_records_several():
    from mmpc.logger import samples as smp

    assert smp.ros_topic("mmpc/mm1/ground_truth/ee_pose") == "/ground_truth/ee_pose"
    assert smp.ros_topic("mmpc/mm1/ground_truth/ee_pose", namespaced=True) == "/mm1/ground_truth/ee_pose"
