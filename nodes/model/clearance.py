"""Does an obstacle set leave room for the robot? The checks run before an obstacle set is used.

    overlaps = robot_overlaps(obstacles, base_pose=(1.87, 0.0, 0.0), q=q0, variant="paper")
    problem = obstacle_set_problem(obstacles, "paper", base_pose=pose, q=q, p_world_goal=goal)  # None or one line

An obstacle that already overlaps the robot cannot be avoided (the OCP's distance rows would
start violated, the plant would start in contact), and one that contains the goal makes the
goal unreachable: the launcher refuses such a launch file, the nodes such a set on the wire.

The robot's bodies, as the OCP and the plant know them (:mod:`mmpc.model.collision`):

- the arm: its covering spheres (radius r + 15 mm, they contain the links' cylinders);
- the base: every box fixed to base_link (the chassis, the WAM's base) and the wheels'
  bounding boxes, exact box-against-obstacle tests (the base's boxes are yawed with the base).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mmpc.model.collision import CollisionModel, collision_model
from mmpc.model.obstacles import Obstacle, signed_distance
from mmpc.model.robot import base_transform

__all__ = ["Overlap", "robot_overlaps", "obstacle_set_problem", "base_bodies"]


@dataclass(frozen=True)
class Overlap:
    """An obstacle that reaches into one of the robot's bodies, by ``depth_m`` (> 0)."""

    obstacle: str
    body: str      # a link name (arm: its covering sphere; base: its box)
    depth_m: float

    def describe(self) -> str:
        return f"obstacle '{self.obstacle}' overlaps {self.body} by {self.depth_m * 1e3:.0f} mm"


def base_bodies(col: CollisionModel) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(link, centre, full sizes) in base_link of the base's boxes and the wheels' bounding boxes
    (axis-aligned in base_link)."""
    out = list(col.base_boxes())
    poses = col.robot.link_poses_base(np.zeros(7))
    for link in col.base_links:
        p, R = poses[link]
        for prim in col.primitives[link]:
            if prim.kind != "cylinder":
                continue
            r, length = prim.size_m
            axis = R @ prim.R_link_shape[:, 2]
            half = np.abs(axis) * length / 2 + r * np.sqrt(np.clip(1.0 - axis ** 2, 0.0, 1.0))
            out.append((link, p + R @ np.asarray(prim.xyz_m), 2 * half))
    return out


def _box_depth(obstacle: Obstacle, c_world: np.ndarray, size: np.ndarray, yaw_rad: float) -> float:
    """How deep ``obstacle`` reaches into an upright box (centre, full sizes, yaw about z); <= 0: apart.

    Upright prisms both: the overlap is that of the footprints (2-D) and of the height intervals."""
    z_overlap = min(obstacle.top_world_m, c_world[2] + size[2] / 2) - max(obstacle.bottom_world_m,
                                                                         c_world[2] - size[2] / 2)
    if z_overlap <= 0:
        return z_overlap
    if obstacle.kind == "sphere":   # exact: the sphere's centre against the box
        return obstacle.size_m[0] - _point_box_distance(np.asarray(obstacle.center_world_m, float), c_world, size,
                                                        yaw_rad)
    if obstacle.kind == "cylinder":  # its disc against the box's rectangle
        centre = np.array([*obstacle.center_world_m[:2], c_world[2]])
        flat = np.array([size[0], size[1], np.inf])
        return min(obstacle.size_m[0] - _point_box_distance(centre, c_world, flat, yaw_rad), z_overlap)
    # box against box: separating axes of the two rectangles
    rects = [(np.asarray(obstacle.center_world_m[:2], float), np.asarray(obstacle.size_m[:2], float) / 2,
              obstacle.yaw_rad), (c_world[:2], size[:2] / 2, yaw_rad)]
    depth = z_overlap
    for _, _, yaw in rects:
        for axis in (np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])):
            lo, hi = [], []
            for c, h, y in rects:
                u = np.array([math.cos(y), math.sin(y)])
                v = np.array([-math.sin(y), math.cos(y)])
                radius = h[0] * abs(u @ axis) + h[1] * abs(v @ axis)
                lo.append(c @ axis - radius)
                hi.append(c @ axis + radius)
            depth = min(depth, min(hi) - max(lo))
    return depth


def _point_box_distance(p: np.ndarray, c: np.ndarray, size: np.ndarray, yaw_rad: float) -> float:
    """Distance of a point to an upright box (0 inside)."""
    d = p - c
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    local = np.array([cy * d[0] + sy * d[1], -sy * d[0] + cy * d[1], d[2]])
    a = np.maximum(np.abs(local) - size / 2, 0.0)
    return float(np.linalg.norm(a))


def robot_overlaps(obstacles: Sequence[Obstacle], base_pose, q, variant: str) -> list[Overlap]:
    """Every (obstacle, body) pair that overlaps with the robot at (base_pose, q), deepest first."""
    if not obstacles:
        return []
    col = collision_model(variant)
    p_world_base, R_world_base = base_transform(base_pose, col.robot.base_height_m)
    yaw = float(base_pose[2])
    spheres_world = p_world_base + col.sphere_centers_base(q) @ R_world_base.T
    boxes = [(link, p_world_base + R_world_base @ c, size) for link, c, size in base_bodies(col)]
    out: list[Overlap] = []
    for ob in obstacles:
        deepest: dict[str, float] = {}
        for link, c, rho in zip(col.sphere_links, spheres_world, col.sphere_radii_m):
            depth = float(rho) - signed_distance(ob, c)
            if depth > 0:
                deepest[str(link)] = max(deepest.get(str(link), 0.0), depth)
        for link, c, size in boxes:
            depth = _box_depth(ob, c, size, yaw)
            if depth > 0:
                deepest[link] = max(deepest.get(link, 0.0), depth)
        out += [Overlap(ob.name, body, d) for body, d in deepest.items()]
    return sorted(out, key=lambda o: -o.depth_m)


def obstacle_set_problem(obstacles: Sequence[Obstacle], variant: str, *, base_pose=None, q=None,
                         p_world_goal=None, where: str = "the robot") -> str | None:
    """One line saying why the set cannot be used with the robot at (``base_pose``, ``q``) and
    the goal position ``p_world_goal`` (each None: not checked), or None when it can."""
    if base_pose is not None and q is not None:
        overlaps = robot_overlaps(obstacles, base_pose, q, variant)
        if overlaps:
            o = overlaps[0]
            more = f" (and {len(overlaps) - 1} more)" if len(overlaps) > 1 else ""
            return (f"obstacle '{o.obstacle}' overlaps {where} ({o.body} by {o.depth_m * 1e3:.0f} mm){more}: "
                    "move or shrink it")
    if p_world_goal is not None:
        for ob in obstacles:
            d = signed_distance(ob, p_world_goal)
            if d < 0:
                p = ", ".join(f"{v:.3f}" for v in np.asarray(p_world_goal, float))
                return (f"obstacle '{ob.name}' contains the goal position [{p}] m ({-d * 1e3:.0f} mm inside): "
                        "move it or the goal")
    return None
