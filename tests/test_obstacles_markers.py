"""Obstacles <-> visualization_msgs/MarkerArray (mmpc.msgs.obstacles): the round trip and every refusal."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mmpc.errors import MessageError
from mmpc.model.obstacles import MAX_OBSTACLES, parse_obstacles
from mmpc.model.scenarios import load_scenarios
from mmpc.msgs import codec
from mmpc.msgs.obstacles import accept_markers, markers_msg, obstacles_from_markers

OBSTACLES = parse_obstacles([
    {"name": "table", "kind": "box", "center_world_m": [2.85, 0.1, 0.36], "size_m": [0.5, 1.4, 0.72], "yaw_rad": 0.4},
    {"name": "ball", "kind": "sphere", "center_world_m": [0.0, -1.0, 1.0], "size_m": [0.2]},
    {"name": "pillar", "kind": "cylinder", "center_world_m": [0.9, 2.0, 1.0], "size_m": [0.15, 2.0]},
])


def wire(msg):
    """Through CDR and back, as a node receives it."""
    return codec.decode(codec.encode(msg), "visualization_msgs/msg/MarkerArray")


def test_round_trip_through_cdr_keeps_every_kind():
    back = obstacles_from_markers(wire(markers_msg(OBSTACLES, 123)))
    assert [o.name for o in back] == [o.name for o in OBSTACLES]
    for a, b in zip(OBSTACLES, back):
        assert (a.kind, a.center_world_m) == (b.kind, b.center_world_m)
        assert np.allclose(a.size_m, b.size_m, atol=1e-12) and len(a.size_m) == len(b.size_m)
        assert math.isclose(a.yaw_rad, b.yaw_rad, abs_tol=1e-12)


def test_markers_are_what_a_viewer_draws():
    msg = markers_msg(OBSTACLES, 5_000_000_000)
    clear, box, ball, pillar = msg.markers
    assert clear.action == 3                                            # DELETEALL: removed obstacles vanish
    assert [m.type for m in (box, ball, pillar)] == [1, 2, 3]           # CUBE, SPHERE, CYLINDER
    assert {m.header.frame_id for m in msg.markers} == {"odom"}
    assert [m.ns for m in (box, ball, pillar)] == ["table", "ball", "pillar"]
    assert (box.scale.x, box.scale.y, box.scale.z) == (0.5, 1.4, 0.72)  # full sizes
    assert (ball.scale.x, ball.scale.y, ball.scale.z) == (0.4, 0.4, 0.4)  # diameters
    assert (pillar.scale.x, pillar.scale.y, pillar.scale.z) == (0.3, 0.3, 2.0)
    q = box.pose.orientation                                            # the yaw about z
    assert math.isclose(2 * math.atan2(q.z, q.w), 0.4) and q.x == q.y == 0.0
    assert all(m.color.a > 0 for m in (box, ball, pillar))
    assert codec.time_to_ns(box.header.stamp) == 5_000_000_000


def test_an_empty_array_is_the_empty_set():
    assert obstacles_from_markers(codec.new("visualization_msgs/msg/MarkerArray")) == ()
    assert obstacles_from_markers(wire(markers_msg(()))) == ()


def _one(**changes):
    """A one-box MarkerArray with fields of its marker replaced (``a__b`` reaches the nested field a.b)."""
    msg = markers_msg(OBSTACLES[:1])
    for path, value in changes.items():
        target = msg.markers[1]
        parts = path.split("__")
        for part in parts[:-1]:
            target = getattr(target, part)
        setattr(target, parts[-1], value)
    return msg


@pytest.mark.parametrize("changes, words", [
    ({"type": 7}, "marker type 7"),                                   # SPHERE_LIST
    ({"type": 10}, "marker type 10"),                                 # MESH_RESOURCE
    ({"action": 2}, "action 2"),                                      # DELETE: a message is the whole set
    ({"pose__position__x": float("nan")}, "not finite"),
    ({"scale__y": float("inf")}, "not finite"),
    ({"scale__z": 0.0}, "sizes > 0"),
    ({"scale__x": -0.1}, "sizes > 0"),
    ({"header__frame_id": "map"}, "frame 'map'"),
    ({"ns": ""}, "empty ns"),
    ({"pose__orientation__x": 0.3826834, "pose__orientation__w": 0.9238795, "pose__orientation__z": 0.0}, "tilts"),
    ({"pose__orientation__w": 2.0, "pose__orientation__z": 0.0}, "norm"),
])
def test_malformed_markers_are_refused_with_the_reason(changes, words):
    with pytest.raises(MessageError, match=words):
        obstacles_from_markers(wire(_one(**changes)))


def test_ellipsoids_and_elliptic_cylinders_are_refused():
    ball = markers_msg(OBSTACLES[1:2])
    ball.markers[1].scale.z = 0.5
    with pytest.raises(MessageError, match="three equal diameters"):
        obstacles_from_markers(ball)
    pillar = markers_msg(OBSTACLES[2:3])
    pillar.markers[1].scale.y = 0.5
    with pytest.raises(MessageError, match="circular"):
        obstacles_from_markers(pillar)


def test_too_many_and_twice_the_same_name_are_refused():
    many = parse_obstacles([{"name": f"b{i}", "kind": "sphere", "center_world_m": [i, 5.0, 1.0], "size_m": 0.1}
                            for i in range(MAX_OBSTACLES)])
    msg = markers_msg(many)
    assert len(obstacles_from_markers(msg)) == MAX_OBSTACLES
    msg.markers.append(markers_msg(OBSTACLES[1:2]).markers[1])
    with pytest.raises(MessageError, match=f"at most {MAX_OBSTACLES}"):
        obstacles_from_markers(msg)
    twice = markers_msg(OBSTACLES[:2])
    twice.markers[2].ns = "table"
    with pytest.raises(MessageError, match="used twice"):
        obstacles_from_markers(twice)


def test_a_zero_quaternion_is_the_identity():
    msg = _one(pose__orientation__z=0.0, pose__orientation__w=0.0)
    assert obstacles_from_markers(msg)[0].yaw_rad == 0.0


def test_a_set_that_overlaps_the_robot_where_it_is_is_refused():
    s = load_scenarios()[1]  # base at x = 1.87 m, tool at [2, 0, 1.42]
    on_tool = parse_obstacles([{"name": "lamp", "kind": "sphere", "center_world_m": [2.0, 0.0, 1.42], "size_m": 0.05}])
    msg = wire(markers_msg(on_tool))
    with pytest.raises(MessageError, match="obstacle 'lamp' overlaps the robot where it is"):
        accept_markers(msg, variant="paper", base_pose=s.initial_base_pose, q=s.initial_q)
    # the same set elsewhere, or before any state is known, is accepted
    assert accept_markers(msg, variant="paper") == on_tool
    away = np.array(s.initial_base_pose) + [0.0, 3.0, 0.0]
    assert accept_markers(msg, variant="paper", base_pose=away, q=s.initial_q) == on_tool
