"""A launch file's ``obstacles:`` section: validated, written once, handed to the plant and the planner."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from mmpc.cli import main as mmpc_main
from mmpc.errors import ConfigError
from mmpc.model.obstacles import parse_obstacles
from mmpc.model.scenarios import load_scenarios
from mmpc.paths import LAUNCH_DIR
from mmpc.plant.params import PlantParams
from mmpc.runtime import launch_file, registry
from mmpc.runtime.launch_file import load_launch_file
from mmpc.tools.scenarios import check_shared_settings

OBSTACLE_FILES = sorted(LAUNCH_DIR.glob("obstacles_*.yaml"))
TABLE1 = load_scenarios()


@dataclasses.dataclass(frozen=True)
class PlantParamsWithObstacles(PlantParams):
    """The plant's schema with the ``obstacles`` field its contract gives it (PlantParams.obstacles)."""

    obstacles: tuple[dict, ...] = ()


@pytest.fixture
def plant_takes_obstacles(monkeypatch):
    """The launcher's view of a plant whose schema has ``obstacles`` (whether or not this branch's has)."""
    real = registry.params_class
    monkeypatch.setattr(registry, "params_class",
                        lambda kind: PlantParamsWithObstacles if kind == "plant" else real(kind))


def write(tmp_path: Path, name: str, text: str) -> Path:
    (tmp_path / "common.yaml").write_text((LAUNCH_DIR / "common.yaml").read_text())
    path = tmp_path / name
    path.write_text(text)
    return path


def test_three_obstacle_scenarios_are_shipped():
    assert {p.name for p in OBSTACLE_FILES} >= {"obstacles_table.yaml", "obstacles_pillar.yaml", "obstacles_shelf.yaml"}


@pytest.mark.parametrize("path", OBSTACLE_FILES, ids=lambda p: p.name)
def test_each_obstacle_scenario_hands_one_list_to_the_plant_and_the_planner(path, plant_takes_obstacles):
    plan = load_launch_file(path)
    check_shared_settings(plan)
    assert plan.obstacles and plan.files == [LAUNCH_DIR / "common.yaml", path]
    given = [o.as_dict() for o in plan.obstacles]
    params = {n.kind: n.params for n in plan.nodes}
    assert params["planner"]["obstacles"] == given and params["plant"]["obstacles"] == given
    assert "obstacles" not in params["estimator"] and "obstacles" not in params["logger"]
    assert parse_obstacles(params["planner"]["obstacles"]) == plan.obstacles
    s = plan.scenario                                 # a stored Table 1 start, a goal of its own
    start = TABLE1[s["start_from"]]
    assert s["initial_base_pose"] == list(start.initial_base_pose) and s["initial_q"] == list(start.initial_q)
    assert s["reference_pose_zyx"] != list(start.reference_pose_zyx)
    assert 0.7 <= s["reference_pose_zyx"][2] <= 1.0   # tool forward or down at 0.7-1.0 m (reachable: see README)


def test_the_real_planner_schema_takes_the_list():
    plan = load_launch_file(LAUNCH_DIR / "obstacles_pillar.yaml")
    planner = next(n for n in plan.nodes if n.kind == "planner")
    assert planner.params["obstacles"] == [o.as_dict() for o in plan.obstacles]


def test_table1_files_have_no_obstacles():
    plan = load_launch_file(LAUNCH_DIR / "scenario_1.yaml")
    assert plan.obstacles == () and next(n for n in plan.nodes if n.kind == "planner").params["obstacles"] == []


BASE = """include: common.yaml
scenario: {start_from: 1, reference_pose_zyx: [2.85, 0.0, 0.95, 0.0, pi, 0.0]}
"""


@pytest.mark.parametrize("obstacles, words", [
    ("[{name: t, kind: cone, center_world_m: [3, 0, 0.3], size_m: [0.1]}]", "obstacles[t].kind: expected one of box"),
    ("[{name: t, kind: box, center_world_m: [3, 0, 0.3], size_m: [0.1, 0.1, -1]}]", "obstacles[t].size_m: expected sizes > 0"),
    ("[{name: t, kind: box, center_world_m: [3, 0], size_m: [0.1, 0.1, 0.1]}]", "obstacles[t].center_world_m: expected 3"),
    ("[{name: t, kind: sphere, center_world_m: [3, 0, 1], size_m: 0.1, colour: red}]", "unknown key(s) colour"),
    ("{name: t}", "key 'obstacles': expected list of mapping"),
    # overlapping the start: a pillar 3 cm into the chassis' front
    ("[{name: post, kind: cylinder, center_world_m: [2.3, 0, 1], size_m: [0.1, 2]}]",
     "obstacle 'post' overlaps the robot's start (base_link by 31 mm)"),
    # a ball on the tool at the start
    ("[{name: lamp, kind: sphere, center_world_m: [2.0, 0, 1.45], size_m: 0.05}]", "obstacle 'lamp' overlaps the robot's start"),
    # the goal inside the table
    ("[{name: table, kind: box, center_world_m: [2.85, 0, 0.6], size_m: [0.5, 1.4, 0.8]}]",
     "obstacle 'table' contains the goal position [2.850, 0.000, 0.950] m"),
])
def test_a_bad_obstacle_is_reported_with_the_file_and_key(tmp_path, capsys, obstacles, words):
    path = write(tmp_path, "bad.yaml", BASE + f"obstacles: {obstacles}\n")
    with pytest.raises(ConfigError) as err:
        load_launch_file(path)
    assert str(path) in str(err.value) and "obstacles" in str(err.value) and words in str(err.value)
    assert "\n" not in str(err.value)
    assert mmpc_main(["launch", str(path), "--check"]) == 2
    assert words in capsys.readouterr().err


def test_obstacles_are_refused_among_a_nodes_own_params(tmp_path):
    path = write(tmp_path, "twice.yaml", BASE + """nodes:
  planner:
    params:
      obstacles: [{name: t, kind: sphere, center_world_m: [0, 3, 1], size_m: 0.1}]
""")
    with pytest.raises(ConfigError, match=r"key 'nodes.planner.params.obstacles': write obstacles once, in the launch "
                                          r"file's top-level 'obstacles:' section"):
        load_launch_file(path)


def test_a_file_on_top_replaces_the_included_list_and_an_empty_one_clears_it(tmp_path):
    write(tmp_path, "with.yaml", BASE + "obstacles: [{name: a, kind: sphere, center_world_m: [0, 3, 1], size_m: 0.1}]\n")
    (tmp_path / "other.yaml").write_text(
        "include: with.yaml\nobstacles: [{name: b, kind: sphere, center_world_m: [0, -3, 1], size_m: 0.2}]\n")
    (tmp_path / "none.yaml").write_text("include: with.yaml\nobstacles: []\n")
    assert [o.name for o in load_launch_file(tmp_path / "with.yaml").obstacles] == ["a"]
    assert [o.name for o in load_launch_file(tmp_path / "other.yaml").obstacles] == ["b"]
    assert load_launch_file(tmp_path / "none.yaml").obstacles == ()


def test_the_error_names_the_file_that_wrote_the_bad_obstacle(tmp_path):
    write(tmp_path, "inc.yaml", BASE + "obstacles: [{name: a, kind: sphere, center_world_m: [0, 3, 1], size_m: 0}]\n")
    top = tmp_path / "top.yaml"
    top.write_text("include: inc.yaml\n")
    with pytest.raises(ConfigError, match=rf"^{tmp_path / 'inc.yaml'}: obstacles\[a\].size_m"):
        load_launch_file(top)


def test_start_from_takes_the_stored_start_and_refuses_a_second_one(tmp_path):
    plan = load_launch_file(write(tmp_path, "s.yaml", BASE))
    assert plan.scenario["initial_q"] == list(TABLE1[1].initial_q) and plan.scenario["id"] is None
    path = write(tmp_path, "both.yaml", "include: common.yaml\nscenario: {start_from: 1, initial_q: [0, 0, 0, 0, 0, 0, 0], "
                                        "reference_pose_zyx: [2.8, 0, 0.95, 0, pi, 0]}\n")
    with pytest.raises(ConfigError, match="give either start_from or the start itself"):
        load_launch_file(path)
    path = write(tmp_path, "nine.yaml", "include: common.yaml\nscenario: {start_from: 9, "
                                        "reference_pose_zyx: [2.8, 0, 0.95, 0, pi, 0]}\n")
    with pytest.raises(ConfigError, match="one of the ids"):
        load_launch_file(path)


def test_the_start_checked_is_the_plants_when_the_file_has_no_scenario(tmp_path, plant_takes_obstacles):
    """No scenario: the plant starts at its params' Table 1 scenario (here 1), the planner aims at its own."""
    text = ((LAUNCH_DIR / "common.yaml").read_text()
            + "obstacles: [{name: post, kind: cylinder, center_world_m: [2.3, 0, 1], size_m: [0.1, 2]}]\n")
    path = tmp_path / "noscenario.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="obstacle 'post' overlaps the robot's start"):
        load_launch_file(path)
    assert launch_file.SCENARIO_TABLE.is_file()


def test_the_graph_lists_the_obstacles():
    from mmpc.runtime.launch import graph_text

    text = graph_text(load_launch_file(LAUNCH_DIR / "obstacles_table.yaml"))
    assert "obstacles (world frame, to the plant and the planner): table (box at [2.85, 0.0, 0.36] m)" in text
    assert "obstacles (" not in graph_text(load_launch_file(LAUNCH_DIR / "scenario_1.yaml"))
