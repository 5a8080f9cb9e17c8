"""Obstacles on the wire: :class:`mmpc.model.obstacles.Obstacle` <-> ``visualization_msgs/MarkerArray``.

    msg = markers_msg(obstacles, stamp_ns)          # what the planner publishes on obstacles/active
    obstacles = obstacles_from_markers(msg)         # what the nodes take from `obstacles` (raises MessageError)

The one place where an obstacle becomes a marker and back (a test round-trips every kind):

=========  ===========  ===========================================  ==========================
kind       marker type  scale (m)                                    orientation
=========  ===========  ===========================================  ==========================
box        CUBE (1)     full sizes x, y, z (``size_m``)              a rotation about z (yaw)
sphere     SPHERE (2)   the diameter, three times                    any (ignored: symmetric)
cylinder   CYLINDER (3) diameter, diameter, height                   about z only (upright)
=========  ===========  ===========================================  ==========================

One marker an obstacle: ``ns`` is its name (``id`` 0), ``pose.position`` its centre, in
``header.frame_id`` ``odom`` (``world`` and an empty frame are taken as odom, anything else
is refused: the nodes do no tf lookup). A message is the whole set: it replaces the previous
one (an empty array clears it). ``DELETEALL`` markers are allowed and skipped (the published
set starts with one, so that viewers drop obstacles that are gone). Refused: a ``DELETE``
marker, any marker type but the three, NaN, sizes <= 0, a tilted box or cylinder, more than
``MAX_OBSTACLES`` obstacles, two markers with one name. Every check ends in :func:`mmpc.model.obstacles.parse_obstacles`.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

from mmpc.errors import ConfigError, MessageError
from mmpc.model.clearance import obstacle_set_problem
from mmpc.model.frames import INERTIAL_FRAMES, ODOM_FRAME
from mmpc.model.obstacles import MAX_OBSTACLES, Obstacle, parse_obstacles
from mmpc.msgs import codec

__all__ = ["MARKER_TYPES", "FRAME", "ACCEPTED_FRAMES", "COLORS_RGBA", "marker_msg", "markers_msg",
           "obstacles_from_markers", "accept_markers", "describe"]

MARKER_TYPES: dict[str, int] = {"box": 1, "sphere": 2, "cylinder": 3}   # visualization_msgs/Marker CUBE, SPHERE, CYLINDER
_KIND_OF_TYPE = {v: k for k, v in MARKER_TYPES.items()}
_ADD, _DELETEALL = 0, 3   # Marker.ADD (= MODIFY), Marker.DELETEALL
FRAME = ODOM_FRAME
ACCEPTED_FRAMES = INERTIAL_FRAMES
#: Colours (r, g, b, a) the planner draws each kind with (translucent: the arm stays visible).
COLORS_RGBA: dict[str, tuple[float, float, float, float]] = {
    "box": (0.85, 0.45, 0.10, 0.6), "sphere": (0.80, 0.15, 0.15, 0.6), "cylinder": (0.55, 0.35, 0.75, 0.6)}
_YAW_TOLERANCE = 1e-6       # |q_x|, |q_y| above this: not a rotation about z
_QUAT_NORM_TOLERANCE = 1e-2  # | ||q|| - 1 | above this: not a rotation
_SPHERE_SCALE_TOLERANCE = 1e-6  # m: a sphere's three diameters must agree (no ellipsoids)


def marker_msg(obstacle: Obstacle, stamp_ns: int = 0, frame_id: str = FRAME) -> Any:
    """The ``visualization_msgs/Marker`` of one obstacle (ADD, lifetime 0 = until replaced)."""
    s = obstacle.size_m
    if obstacle.kind == "box":
        scale = (s[0], s[1], s[2])
    elif obstacle.kind == "sphere":
        scale = (2 * s[0],) * 3
    else:
        scale = (2 * s[0], 2 * s[0], s[1])
    half = obstacle.yaw_rad / 2
    r, g, b, a = COLORS_RGBA[obstacle.kind]
    return codec.new(
        "visualization_msgs/msg/Marker", header=codec.header(stamp_ns, frame_id), ns=obstacle.name, id=0,
        type=MARKER_TYPES[obstacle.kind], action=_ADD,
        pose=codec.new("geometry_msgs/msg/Pose",
                       position=codec.new("geometry_msgs/msg/Point", x=float(obstacle.center_world_m[0]),
                                          y=float(obstacle.center_world_m[1]), z=float(obstacle.center_world_m[2])),
                       orientation=codec.new("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=math.sin(half),
                                             w=math.cos(half))),
        scale=codec.new("geometry_msgs/msg/Vector3", x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
        color=codec.new("std_msgs/msg/ColorRGBA", r=r, g=g, b=b, a=a))


def markers_msg(obstacles: Sequence[Obstacle], stamp_ns: int = 0, frame_id: str = FRAME) -> Any:
    """The whole set as a ``visualization_msgs/MarkerArray``: a DELETEALL first, then one marker each."""
    clear = codec.new("visualization_msgs/msg/Marker", header=codec.header(stamp_ns, frame_id), action=_DELETEALL)
    return codec.new("visualization_msgs/msg/MarkerArray",
                     markers=[clear, *(marker_msg(o, stamp_ns, frame_id) for o in obstacles)])


def obstacles_from_markers(msg: Any, source: str = "obstacles") -> tuple[Obstacle, ...]:
    """The obstacle set a MarkerArray describes; raises :class:`MessageError` (one line, naming
    the marker and what was expected) when it describes none."""
    items: list[dict[str, Any]] = []
    for i, m in enumerate(msg.markers):
        where = f"{source}: marker {i}" + (f" (ns '{m.ns}')" if m.ns else "")
        if m.action == _DELETEALL:
            continue
        if m.action != _ADD:
            raise MessageError(f"{where}: action {m.action} (expected ADD 0 or DELETEALL 3: a message is the "
                               "whole set, send the obstacles that remain)")
        if m.type not in _KIND_OF_TYPE:
            raise MessageError(f"{where}: marker type {m.type} (expected CUBE 1, SPHERE 2 or CYLINDER 3)")
        if m.header.frame_id not in ACCEPTED_FRAMES:
            raise MessageError(f"{where}: frame '{m.header.frame_id}' (expected {FRAME})")
        if not m.ns:
            raise MessageError(f"{where}: empty ns (expected the obstacle's name)")
        kind = _KIND_OF_TYPE[m.type]
        p, o, s = m.pose.position, m.pose.orientation, m.scale
        values = [p.x, p.y, p.z, o.x, o.y, o.z, o.w, s.x, s.y, s.z]
        if not all(math.isfinite(v) for v in values):
            raise MessageError(f"{where}: a position, orientation or scale is not finite ({values})")
        yaw = _yaw_of(o.x, o.y, o.z, o.w, kind, where)
        if kind == "box":
            size: list[float] = [s.x, s.y, s.z]
        elif kind == "sphere":
            if max(s.x, s.y, s.z) - min(s.x, s.y, s.z) > _SPHERE_SCALE_TOLERANCE:
                raise MessageError(f"{where}: sphere scale {[s.x, s.y, s.z]} (expected three equal diameters)")
            size = [s.x / 2]
        else:
            if abs(s.x - s.y) > _SPHERE_SCALE_TOLERANCE:
                raise MessageError(f"{where}: cylinder scale x {s.x} != y {s.y} (expected a circular cylinder)")
            size = [s.x / 2, s.z]
        item: dict[str, Any] = {"name": m.ns, "kind": kind, "center_world_m": [p.x, p.y, p.z], "size_m": size}
        if kind == "box":
            item["yaw_rad"] = yaw
        items.append(item)
    if len(items) > MAX_OBSTACLES:
        raise MessageError(f"{source}: {len(items)} obstacles, at most {MAX_OBSTACLES} are supported")
    try:
        return parse_obstacles(items, source=source)
    except ConfigError as exc:
        raise MessageError(str(exc)) from None


def _yaw_of(x: float, y: float, z: float, w: float, kind: str, where: str) -> float:
    """The yaw of a quaternion that turns about z only (an all-zero quaternion is the identity)."""
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if norm == 0.0:
        return 0.0
    if abs(norm - 1.0) > _QUAT_NORM_TOLERANCE:
        raise MessageError(f"{where}: orientation quaternion of norm {norm:.4g} (expected 1)")
    if kind == "sphere":
        return 0.0
    if max(abs(x), abs(y)) / norm > _YAW_TOLERANCE:
        raise MessageError(f"{where}: orientation ({x:.3g}, {y:.3g}, {z:.3g}, {w:.3g}) tilts the {kind} "
                           "(expected a rotation about z only: obstacles stand upright)")
    yaw = 2.0 * math.atan2(z, w)
    if kind == "cylinder":
        return 0.0
    return float(math.remainder(yaw, 2 * math.pi))


def describe(obstacles: Sequence[Obstacle]) -> str:
    """``table (box), pillar (cylinder)`` or ``none``: for logs and statuses."""
    return ", ".join(f"{o.name} ({o.kind})" for o in obstacles) or "none"



def accept_markers(msg: Any, *, variant: str, base_pose=None, q=None, source: str = "obstacles") -> tuple[Obstacle, ...]:
    """The set a received MarkerArray asks for, if a node may use it: well formed
    (:func:`obstacles_from_markers`) and clear of the robot at (``base_pose``, ``q``), its
    latest known configuration (None: not known yet, not checked). Raises MessageError."""
    obstacles = obstacles_from_markers(msg, source)
    problem = obstacle_set_problem(obstacles, variant, base_pose=base_pose, q=q, where="the robot where it is")
    if problem is not None:
        raise MessageError(f"{source}: {problem}")
    return obstacles
