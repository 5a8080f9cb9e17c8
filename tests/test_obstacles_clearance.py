"""mmpc.model.clearance: which obstacles overlap the robot, checked against brute-force sampling."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mmpc.model.clearance import base_bodies, obstacle_set_problem, robot_overlaps
from mmpc.model.collision import collision_model
from mmpc.model.obstacles import parse_obstacles
from mmpc.model.robot import base_transform
from mmpc.model.scenarios import load_scenarios

S1 = load_scenarios()[1]   # base at (1.87, 0, 0), tool level at [2, 0, 1.42]


def obstacle(**kw):
    return parse_obstacles([{"name": "o", **kw}])[0]


@pytest.mark.parametrize("variant", ["paper", "pedestal"])
def test_nothing_overlaps_a_start_when_the_obstacles_are_away(variant):
    far = parse_obstacles([{"name": "wall", "kind": "box", "center_world_m": [0.0, 4.0, 1.0], "size_m": [8, 0.2, 2]}])
    for s in load_scenarios(variant=variant).values():
        assert robot_overlaps(far, s.initial_base_pose, s.initial_q, variant) == []


def test_a_box_on_the_chassis_a_ball_at_the_tool_and_a_pillar_at_the_bumper():
    box = obstacle(kind="box", center_world_m=[1.60, 0.0, 0.55], size_m=[0.2, 0.2, 0.2])   # on the plate, behind the arm
    ball = obstacle(kind="sphere", center_world_m=[2.0, 0.0, 1.5], size_m=[0.05])          # just above the tool
    pillar = obstacle(kind="cylinder", center_world_m=[2.30, 0.0, 1.0], size_m=[0.1, 2.0])  # 3 cm into the front
    found = {o.body for o in robot_overlaps([box], S1.initial_base_pose, S1.initial_q, "paper")}
    assert "base_link" in found
    found = {o.body for o in robot_overlaps([ball], S1.initial_base_pose, S1.initial_q, "paper")}
    assert "wam_link7" in found and "base_link" not in found
    (o, *_) = robot_overlaps([pillar], S1.initial_base_pose, S1.initial_q, "paper")
    assert o.body == "base_link" and math.isclose(o.depth_m, S1.initial_base_pose[0] + 0.36 - 2.20, abs_tol=1e-9)
    # 2 cm in front of the bumper: clear
    clear = obstacle(kind="cylinder", center_world_m=[2.35, 0.0, 1.0], size_m=[0.1, 2.0])
    assert robot_overlaps([clear], S1.initial_base_pose, S1.initial_q, "paper") == []


def _inside(ob, pts: np.ndarray) -> np.ndarray:
    """Which points lie inside the obstacle (written here, independently of mmpc.model.obstacles)."""
    d = pts - np.asarray(ob.center_world_m)
    if ob.kind == "sphere":
        return np.linalg.norm(d, axis=1) <= ob.size_m[0]
    if ob.kind == "cylinder":
        return (np.hypot(d[:, 0], d[:, 1]) <= ob.size_m[0]) & (np.abs(d[:, 2]) <= ob.size_m[1] / 2)
    c, s = math.cos(ob.yaw_rad), math.sin(ob.yaw_rad)
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], 1)
    return np.all(np.abs(local) <= np.asarray(ob.size_m) / 2, axis=1)


def _sample_base_hit(ob, base_pose, step_m: float) -> bool:
    """Brute force: does the obstacle hold a point of a grid over the base's boxes' faces, or the
    box its centre? (Two convex bodies overlap iff one holds a point of the other's surface or
    all of the other.)"""
    col = collision_model("paper")
    p_wb, R_wb = base_transform(base_pose, col.robot.base_height_m)
    for _, c, size in base_bodies(col):
        axes = [np.linspace(-s / 2, s / 2, max(2, int(np.ceil(s / step_m)) + 1)) for s in size]
        faces = []
        for i in range(3):
            for side in (-size[i] / 2, size[i] / 2):
                grid = list(axes)
                grid[i] = np.array([side])
                faces.append(np.stack(np.meshgrid(*grid, indexing="ij"), -1).reshape(-1, 3))
        pts = np.concatenate(faces) + c
        if _inside(ob, p_wb + pts @ R_wb.T).any():
            return True
        centre_local = R_wb.T @ (np.asarray(ob.center_world_m) - p_wb) - c
        if np.all(np.abs(centre_local) <= size / 2):
            return True
    return False


def test_the_base_test_agrees_with_sampling_for_turned_boxes_spheres_and_cylinders():
    rng = np.random.default_rng(3)
    checked = hits = 0
    for _ in range(2000):
        kind = ["box", "sphere", "cylinder"][rng.integers(3)]
        c = [rng.uniform(-0.7, 0.7), rng.uniform(-0.6, 0.6), rng.uniform(-0.1, 0.6)]
        size = {"box": list(rng.uniform(0.05, 0.4, 3)), "sphere": [rng.uniform(0.03, 0.2)],
                "cylinder": [rng.uniform(0.03, 0.2), rng.uniform(0.05, 0.4)]}[kind]
        ob = obstacle(kind=kind, center_world_m=c, size_m=size, **({"yaw_rad": rng.uniform(-3, 3)} if kind == "box" else {}))
        base_pose = (0.0, 0.0, float(rng.uniform(-math.pi, math.pi)))
        overlaps = [o for o in robot_overlaps([ob], base_pose, np.zeros(7), "paper") if not o.body.startswith("wam_link")]
        depth = max((o.depth_m for o in overlaps), default=0.0)
        if 0 < depth < 0.01:
            continue  # within the grid's resolution of the boundary
        sampled = _sample_base_hit(ob, base_pose, step_m=0.005)
        if not overlaps and sampled:
            pytest.fail(f"{ob} reaches into the base (sampling) but no overlap was found")
        if overlaps and not sampled:
            pytest.fail(f"{ob}: overlap {overlaps[0]} found, but no sample of the base lies inside it")
        checked += 1
        hits += bool(overlaps)
        if checked >= 80:
            break
    assert checked >= 80 and 15 <= hits <= 65   # both answers were exercised


def test_the_problem_names_the_obstacle_and_what_it_holds():
    pillar = parse_obstacles([{"name": "pillar", "kind": "cylinder", "center_world_m": [2.3, 0.0, 1.0],
                               "size_m": [0.1, 2.0]}])
    text = obstacle_set_problem(pillar, "paper", base_pose=S1.initial_base_pose, q=S1.initial_q,
                                where="the robot's start")
    assert text.startswith("obstacle 'pillar' overlaps the robot's start (base_link by 31 mm)")
    text = obstacle_set_problem(pillar, "paper", p_world_goal=[2.3, 0.05, 0.9])
    assert text.startswith("obstacle 'pillar' contains the goal position [2.300, 0.050, 0.900] m")
    assert obstacle_set_problem(pillar, "paper", p_world_goal=[2.5, 0.0, 0.9]) is None
    assert obstacle_set_problem(pillar, "paper") is None   # nothing to check against
