"""The stored Table 1 starts reproduce the paper's initial poses; the loader refuses bad files."""
import math

import numpy as np
import pytest

from mmpc.errors import ConfigError
from mmpc.model.pose import rot_zyx
from mmpc.model.robot import cached_robot
from mmpc.model.scenarios import format_angle, load_scenarios, parse_number, scenario_file
from mmpc.model.variants import VARIANTS

PI = math.pi
# The paper's Table 1, written here from the paper (independent of tools/initial_configs.py)
TABLE_1 = {
    1: ([2, 0, 1.42, 0, 0, 0], [0, 0, 0.5, PI, 0, 0]),
    2: ([2, 2, 1.42, 0, 0, 0], [0, 0, 0.5, PI / 2, 0, 0]),
    3: ([0, 2, 1.42, 0, 0, 0], [0, 0, 0.5, 0, PI / 2, 0]),
    4: ([-2, 2, 1.42, 0, 0, 0], [0, 0, 0.5, 0, PI, 0]),
    5: ([-2, 0, 1.42, 0, 0, 0], [0, 0, 0.5, 0, 0, PI / 2]),
    6: ([-2, -2, 1.42, 0, 0, 0], [0, 0, 0.5, 0, 0, PI]),
    7: ([0, -2, 1.42, 0, 0, 0], [0, 0, 0.5, 0, 0, 0]),
    8: ([2, -2, 1.42, 0, 0, 0], [0, 0, 0.5, PI, 0, 0]),
}


@pytest.mark.parametrize("variant", VARIANTS)
def test_stored_starts_reproduce_table1(variant, capsys):
    robot = cached_robot(variant)
    scenarios = load_scenarios(variant=variant)
    assert sorted(scenarios) == list(range(1, 9))
    lines = []
    for sid, (init, ref) in TABLE_1.items():
        s = scenarios[sid]
        assert s.robot_variant == variant
        assert np.array_equal(s.initial_ee_pose_zyx, init) and np.array_equal(s.reference_pose_zyx, ref)
        p, R = robot.fk_world_ee(s.initial_base_pose, s.initial_q)
        assert np.abs(p - np.array(init[:3])).max() < 1e-6
        assert np.abs(R - rot_zyx(*init[3:])).max() < 1e-6
        assert robot.within_limits(s.initial_q)
        assert s.initial_base_pose[2] == 0.0                      # base yaw 0
        m = robot.manipulability(s.initial_q)
        assert m > 0 and abs(m - s.initial_manipulability) <= 1e-5 * m
        lines.append(f"{sid}: det(J J^T) = {m:.4g}")
        assert np.allclose(s.R_ref, rot_zyx(*ref[3:])) and np.array_equal(s.p_ref, ref[:3])
    with capsys.disabled():
        print(f"\n{variant} starts: " + "; ".join(lines))


def test_paper_start_is_a_bent_posture_not_the_singular_straight_up_one():
    s = load_scenarios()[1]
    assert s.initial_q[3] > 0.3                                        # elbow bent
    assert cached_robot("paper").manipulability(np.zeros(7)) < 1e-20    # q = 0 is singular


def test_angles_as_exact_expressions():
    assert parse_number("pi", "x") == PI and parse_number("-pi/2", "x") == -PI / 2
    assert parse_number("2*pi/3", "x") == 2 * PI / 3 and parse_number(0.5, "x") == 0.5
    for x in (PI, PI / 2, -PI / 4, 2 * PI / 3, 0.3):
        assert parse_number(format_angle(x), "x") == x
    for bad in ("pie", "nan", float("nan"), True, None, "1/0"):
        with pytest.raises(ConfigError):
            parse_number(bad, "x")


def _write(tmp_path, text):
    path = tmp_path / "t.yaml"
    path.write_text(text)
    return path


GOOD = """robot_variant: paper
scenarios:
  1:
    initial_ee_pose_zyx: [2, 0, 1.42, 0, 0, 0]
    reference_pose_zyx: [0, 0, 0.5, pi, 0, 0]
    initial_base_pose: [1.8, 0, 0]
    initial_q: [0, 0, 0, 0, 0, 0, 0]
"""


@pytest.mark.parametrize("text, fragment", [
    (GOOD.replace("[1.8, 0, 0]", "[1.8, 0]"), "initial_base_pose: expected a list of 3 numbers"),
    (GOOD.replace("pi, 0, 0]", "pi, 0, .nan]"), "reference_pose_zyx[5]: expected a finite number"),
    (GOOD.replace("    initial_q", "    q0"), "missing keys ['initial_q'], unknown keys ['q0']"),
    (GOOD.replace("paper", "tall"), "robot_variant: expected one of"),
    (GOOD + "extra: 1\n", "expected exactly the keys"),
    ("scenarios: [", "invalid YAML"),
    ("- 1\n", "expected a mapping at the top"),
])
def test_bad_files_give_one_line_errors(tmp_path, text, fragment):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scenarios(path)
    message = str(info.value)
    assert fragment in message and str(path) in message and "\n" not in message


def test_good_minimal_file_loads(tmp_path):
    s = load_scenarios(_write(tmp_path, GOOD))[1]
    assert s.reference_pose_zyx[3] == PI and s.initial_manipulability is None


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenarios(tmp_path / "none.yaml")
    assert scenario_file("pedestal").name == "table1_pedestal.yaml"


def test_one_resolution_of_a_nodes_start_and_goal():
    """mmpc.model.scenarios.resolve_start / resolve_goal: the launch scenario, else the node's own, else Table 1's
    (the launch scenario's id first); the plant, the planner and the launcher's obstacle check all use them."""
    from mmpc.model.scenarios import resolve_goal, resolve_start

    table = load_scenarios()
    s3, s5 = table[3], table[5]
    launch = {"id": 5, "initial_base_pose": [0.1, 0.2, 0.3], "initial_q": [0.0] * 7,
              "reference_pose_zyx": [1.0, 0.5, 0.9, 0.0, 0.0, 0.0]}
    assert resolve_start(launch, (9.0, 9.0, 0.0), [1.0] * 7, 3) == ((0.1, 0.2, 0.3), (0.0,) * 7)
    assert resolve_start(None, (9.0, 9.0, 0.0), [1.0] * 7, 3) == ((9.0, 9.0, 0.0), (1.0,) * 7)
    assert resolve_start({"id": 5}, None, None, 3)[0] == tuple(float(v) for v in s5.initial_base_pose)
    assert resolve_start(None, None, None, 3)[1] == tuple(float(v) for v in s3.initial_q)
    p, R, source = resolve_goal(launch, [1.2, 0.0, 1.0], (0.0, 0.0, 0.0), 3)
    assert source == "params goal" and p.tolist() == [1.2, 0.0, 1.0] and np.allclose(R, np.eye(3))
    p, R, source = resolve_goal(launch, None, None, 3)
    assert source == "launch scenario 5" and p.tolist() == [1.0, 0.5, 0.9]
    p, R, source = resolve_goal(None, None, None, 3)
    assert source == "scenario 3" and np.array_equal(p, s3.p_ref) and np.array_equal(R, s3.R_ref)
    with pytest.raises(ConfigError, match="unknown scenario 9"):
        resolve_goal({"id": 9}, None, None, 3)
