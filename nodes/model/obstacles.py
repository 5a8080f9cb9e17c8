"""Obstacles in the world frame, as data: boxes, spheres and upright cylinders, with names.

    obstacles = parse_obstacles(launch["obstacles"], source="launch_configs/obstacles_table.yaml")
    d = signed_distance(obstacles[0], np.array([0.5, 0.0, 0.8]))     # m, < 0 inside

One definition of the geometry serves every part: the plant loads each obstacle as a PyBullet
body (``PlantSim.set_obstacles``), the OCP constrains the robot's spheres against it with the same
signed distance written in CasADi (:func:`signed_distance_sx`, also evaluated numerically by
the checks), and the planner publishes it as a ``visualization_msgs/Marker``.

An obstacle's ``size_m`` depends on its kind:
  box       (length x, width y, height z), turned by ``yaw_rad`` about the world's z axis
  sphere    (radius,)
  cylinder  (radius, height), its axis upright (the world's z axis): a pillar, a table leg
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, Mapping, Sequence

import casadi as ca
import numpy as np

from mmpc.errors import ConfigError

__all__ = ["Obstacle", "ObstacleKind", "KINDS", "parse_obstacles", "signed_distance", "signed_distance_sx",
           "footprint_signed_distance_sx", "size3", "MAX_OBSTACLES"]

ObstacleKind = Literal["box", "sphere", "cylinder"]
KINDS: dict[str, int] = {"box": 3, "sphere": 1, "cylinder": 2}   # kind -> number of size values
#: The OCP reserves this many obstacle slots (unused slots are parked far away): a new set of
#: obstacles is a change of parameters, not of the problem's structure.
MAX_OBSTACLES = 8


@dataclass(frozen=True)
class Obstacle:
    """One obstacle: a primitive at ``center_world_m`` (its centre), in the world frame."""

    name: str
    kind: ObstacleKind
    center_world_m: tuple[float, float, float]
    size_m: tuple[float, ...]
    yaw_rad: float = 0.0

    @property
    def half_extents_m(self) -> np.ndarray:
        """Half sizes along the obstacle's own axes (x, y, z): the box's, or the bounding box's."""
        s = self.size_m
        if self.kind == "box":
            return np.array(s, float) / 2
        if self.kind == "sphere":
            return np.full(3, s[0])
        return np.array([s[0], s[0], s[1] / 2])

    @property
    def top_world_m(self) -> float:
        return float(self.center_world_m[2] + self.half_extents_m[2])

    @property
    def bottom_world_m(self) -> float:
        return float(self.center_world_m[2] - self.half_extents_m[2])

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "kind": self.kind, "center_world_m": list(self.center_world_m),
                "size_m": list(self.size_m), "yaw_rad": self.yaw_rad}


def _numbers(value: Any, n: int, where: str) -> tuple[float, ...]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    try:
        v = tuple(float(x) for x in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected {n} numbers, got {value!r}") from None
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise ConfigError(f"{where}: expected {n} finite numbers, got {value!r}")
    return v


def parse_obstacles(items: Sequence[Mapping[str, Any]] | None, source: str = "obstacles") -> tuple[Obstacle, ...]:
    """Validate a list of obstacle mappings (a launch file's ``obstacles:`` section, a message).

    Each item: ``name`` (unique), ``kind`` (box, sphere, cylinder), ``center_world_m`` (3),
    ``size_m`` (see the module doc; every size > 0), optional ``yaw_rad`` (boxes). Raises
    ConfigError naming the item and the key."""
    if items is None:
        return ()
    if not isinstance(items, (list, tuple)):
        raise ConfigError(f"{source}: expected a list of obstacles, got {type(items).__name__}")
    if len(items) > MAX_OBSTACLES:
        raise ConfigError(f"{source}: {len(items)} obstacles, at most {MAX_OBSTACLES} are supported")
    out: list[Obstacle] = []
    names: set[str] = set()
    for i, item in enumerate(items):
        where = f"{source}[{i}]"
        if not isinstance(item, Mapping):
            raise ConfigError(f"{where}: expected a mapping with name, kind, center_world_m, size_m")
        unknown = sorted(set(item) - {"name", "kind", "center_world_m", "size_m", "yaw_rad"})
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)} "
                              "(expected name, kind, center_world_m, size_m, yaw_rad)")
        name = item.get("name")
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{where}.name: expected a non-empty string, got {name!r}")
        if name in names:
            raise ConfigError(f"{where}.name: {name!r} is used twice")
        names.add(name)
        where = f"{source}[{name}]"
        kind = item.get("kind")
        if kind not in KINDS:
            raise ConfigError(f"{where}.kind: expected one of {', '.join(KINDS)}, got {kind!r}")
        center = _numbers(item.get("center_world_m"), 3, f"{where}.center_world_m")
        size = _numbers(item.get("size_m"), KINDS[kind], f"{where}.size_m")
        if not all(s > 0 for s in size):
            raise ConfigError(f"{where}.size_m: expected sizes > 0, got {list(size)}")
        yaw = _numbers(item.get("yaw_rad", 0.0), 1, f"{where}.yaw_rad")[0]
        if kind != "box" and yaw != 0.0:
            raise ConfigError(f"{where}.yaw_rad: only a box can be turned ({kind} is symmetric about z)")
        out.append(Obstacle(name, kind, center, size, yaw))  # type: ignore[arg-type]
    return tuple(out)


# ------------------------------------------------------------------ signed distances
def signed_distance_sx(kind: str, point, center, size, yaw):
    """Signed distance (m; < 0 inside) of ``point`` (3, world) to an obstacle, in CasADi.

    ``center``, ``size`` (3: box full sizes; sphere (r, 0, 0); cylinder (r, height, 0)) and
    ``yaw`` may be symbolic (OCP parameters). The outside part is the Euclidean distance, with
    a 1e-12 m^2 floor under the square root so its derivative exists at the surface."""
    d = point - center
    if kind == "sphere":
        return ca.sqrt(ca.sumsqr(d) + 1e-12) - size[0]
    if kind == "cylinder":
        a = ca.vertcat(ca.sqrt(d[0] ** 2 + d[1] ** 2 + 1e-12) - size[0], ca.fabs(d[2]) - size[1] / 2)
        return ca.sqrt(ca.sumsqr(ca.fmax(a, 0.0)) + 1e-12) + ca.fmin(ca.fmax(a[0], a[1]), 0.0)
    c, s = ca.cos(yaw), ca.sin(yaw)
    local = ca.vertcat(c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2])   # Rz(yaw)^T d
    a = ca.fabs(local) - size / 2
    return ca.sqrt(ca.sumsqr(ca.fmax(a, 0.0)) + 1e-12) + ca.fmin(ca.fmax(ca.fmax(a[0], a[1]), a[2]), 0.0)


def footprint_signed_distance_sx(kind: str, point_xy, center, size, yaw):
    """Signed distance in the ground plane (m) of ``point_xy`` to the obstacle's footprint: for
    the base, which meets any obstacle that reaches below its top plate by its sides."""
    d = point_xy - center[0:2]
    if kind in ("sphere", "cylinder"):
        return ca.sqrt(ca.sumsqr(d) + 1e-12) - size[0]
    c, s = ca.cos(yaw), ca.sin(yaw)
    local = ca.vertcat(c * d[0] + s * d[1], -s * d[0] + c * d[1])
    a = ca.fabs(local) - size[0:2] / 2
    return ca.sqrt(ca.sumsqr(ca.fmax(a, 0.0)) + 1e-12) + ca.fmin(ca.fmax(a[0], a[1]), 0.0)


def size3(obstacle: Obstacle) -> np.ndarray:
    """The obstacle's size as the 3 numbers :func:`signed_distance_sx` takes."""
    s = list(obstacle.size_m) + [0.0] * (3 - len(obstacle.size_m))
    return np.array(s, float)


def signed_distance(obstacle: Obstacle, point_world_m) -> float:
    """Numeric signed distance (m; < 0 inside) of a point to ``obstacle`` (the same formula)."""
    return float(_SD_FN[obstacle.kind](np.asarray(point_world_m, float), np.asarray(obstacle.center_world_m, float),
                                       size3(obstacle), obstacle.yaw_rad))


def _sd_function(kind: str) -> ca.Function:
    p, c, s, y = ca.SX.sym("p", 3), ca.SX.sym("c", 3), ca.SX.sym("s", 3), ca.SX.sym("yaw")
    return ca.Function(f"sd_{kind}", [p, c, s, y], [signed_distance_sx(kind, p, c, s, y)])


_SD_FN = {kind: _sd_function(kind) for kind in KINDS}
