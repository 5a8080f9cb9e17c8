"""Contacts of the simulated robot: the URDF's own shapes, measured by PyBullet (ground truth).

    checker = ContactChecker.standalone("paper")          # its own DIRECT client, fixed base
    checker.set_configuration(q, base_pose=(x, y, yaw))
    for c in checker.contacts(tol_m=0.001): print(c)      # wam_link3 / base_link 12.3 mm

A contact is a pair of bodies closer than zero: PyBullet's closest points (GJK/EPA on the
URDF's boxes and cylinders) give the signed distance, so a penetration depth is known however
deep it is. Checked: every pair of the robot's links the SRDF does not disable
(``mmpc.model.collision``), every link against the floor (z = 0) but the wheels, and every link
against each obstacle body. The physics does not respond to these contacts (the simulated arm
would pass through; PyBullet's self-collision stays off): the checker only measures, so that
a contact is counted at its true depth instead of being hidden by a contact force.

A broad phase keeps the check cheap enough for every physics step: PyBullet's axis-aligned
bounding boxes of the links (13 ``getAABB`` calls) rule out every pair whose boxes are apart by
more than the distance asked for, and only the rest go to ``getClosestPoints``. With nothing
near, a check then costs about half a physics step (all 64 pairs and the floor, without it,
about 2.5 steps; nodes/plant/README.md has the benchmark). The boxes contain the shapes, so no
pair within the distance is ever ruled out (``broad_phase=False`` checks every pair: the tests
compare the two).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from mmpc.model.collision import CollisionModel, collision_model
from mmpc.model.variants import urdf_path
from mmpc.plant.bullet import BoundBullet

__all__ = ["Contact", "ContactChecker", "FLOOR"]

FLOOR = "floor"


@dataclass(frozen=True)
class Contact:
    """Two bodies overlapping by ``depth_m`` (> 0), at ``point_world_m``."""

    body_a: str
    body_b: str
    depth_m: float
    point_world_m: tuple[float, float, float]

    @property
    def pair(self) -> str:
        return f"{self.body_a}/{self.body_b}"

    def __str__(self) -> str:
        return f"{self.pair} {1e3 * self.depth_m:.1f} mm"


class ContactChecker:
    """Signed distances between the robot's links, the floor and obstacle bodies (module doc)."""

    def __init__(self, bullet, robot_body: int, link_index: dict[str, int], collision: CollisionModel,
                 floor_exempt: Iterable[str] | None = None):
        """``bullet``: pybullet's functions bound to a client (an object with ``getClosestPoints``
        etc.); ``link_index``: link name -> PyBullet link index (-1 for the root)."""
        self._bc = bullet
        self.robot_body = robot_body
        self.collision = collision
        self._index = dict(link_index)
        missing = [n for n in collision.primitives if n not in self._index]
        if missing:
            raise ValueError(f"contact checker: links {missing} of the collision model are not in the PyBullet body")
        self.pairs = [(a, b, self._index[a], self._index[b]) for a, b in collision.checked_pairs]
        exempt = set(floor_exempt if floor_exempt is not None else
                     (n for n in collision.base_links if n.startswith("wheel_")))
        self.floor_links = [(n, self._index[n]) for n in sorted(collision.primitives) if n not in exempt]
        self._floor = self._add_floor()
        self.obstacles: dict[str, int] = {}
        # broad phase: one row a link, in this order; pairs and floor links as rows
        self._links = sorted(collision.primitives)
        self._link_rows_index = [self._index[n] for n in self._links]
        row = {n: i for i, n in enumerate(self._links)}
        self._pair_rows = [(row[a], row[b]) for a, b, *_ in self.pairs]
        self._floor_rows = [row[n] for n, _ in self.floor_links]
        self._obstacle_aabb: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {}
        self._joints: dict[str, int] = {}  # standalone checkers: joint name -> PyBullet joint index
        self._owns_client: int | None = None  # standalone checkers: their own PyBullet client

    # ------------------------------------------------------------------ set-up
    @classmethod
    def standalone(cls, variant: str = "paper", collision: CollisionModel | None = None) -> "ContactChecker":
        """A checker with its own PyBullet DIRECT client and the planar URDF (for tests, studies)."""
        import pybullet

        cid = pybullet.connect(pybullet.DIRECT)
        bc = BoundBullet(cid)
        body = bc.loadURDF(str(urdf_path(variant, planar=True)), useFixedBase=True)
        index = {bc.getBodyInfo(body)[0].decode(): -1}
        joints = {}
        for j in range(bc.getNumJoints(body)):
            info = bc.getJointInfo(body, j)
            index[info[12].decode()] = j
            joints[info[1].decode()] = j
        checker = cls(bc, body, index, collision or collision_model(variant))
        checker._joints = joints
        checker._owns_client = cid
        return checker

    def _add_floor(self) -> int:
        bc = self._bc
        shape = bc.createCollisionShape(bc.GEOM_PLANE)
        floor = bc.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape)
        bc.setCollisionFilterGroupMask(floor, -1, 0, 0)   # measured only: no contact forces
        return floor

    def add_obstacle_body(self, name: str, body: int) -> None:
        """Check every link against ``body`` (an obstacle the caller created) from now on."""
        self.obstacles[name] = body
        lo, hi = self._bc.getAABB(body, -1)   # static: its box once
        self._obstacle_aabb[name] = (tuple(lo), tuple(hi))

    def remove_obstacle_body(self, name: str) -> None:
        self.obstacles.pop(name, None)
        self._obstacle_aabb.pop(name, None)

    def set_configuration(self, q, base_pose=(0.0, 0.0, 0.0)) -> None:
        """Standalone checkers only: put the robot at (x, y, yaw) with arm angles q."""
        bc = self._bc
        names = ("base_x_joint", "base_y_joint", "base_yaw_joint", *self.collision.robot.arm_joint_names)
        for name, value in zip(names, (*base_pose, *np.asarray(q, float))):
            bc.resetJointState(self.robot_body, self._joints[name], float(value))

    def close(self) -> None:
        cid = getattr(self, "_owns_client", None)
        if cid is not None:
            import pybullet

            pybullet.disconnect(cid)
            self._owns_client = None

    # ------------------------------------------------------------------ the check
    def _link_aabbs(self) -> list[tuple[tuple[float, ...], tuple[float, ...]]]:
        """World AABBs (lower, upper corner) of the links, in ``self._links`` order (plain Python:
        for 13 boxes and 64 pairs it is several times faster than numpy's small-array overhead)."""
        bc, body = self._bc, self.robot_body
        return [bc.getAABB(body, i) for i in self._link_rows_index]

    def distances(self, max_distance_m: float = 0.0,
                  broad_phase: bool = True) -> dict[str, tuple[float, tuple[float, float, float]]]:
        """``"a/b"`` -> (signed distance, point) for every checked pair closer than max_distance_m.

        ``broad_phase``: skip the pairs whose bounding boxes are farther apart than
        max_distance_m on some axis (their distance is larger still): same result, faster."""
        bc, body = self._bc, self.robot_body
        out: dict[str, tuple[float, tuple[float, float, float]]] = {}

        def closest(key: str, points) -> None:
            if points:
                best = min(points, key=lambda p: p[8])
                x, y, z = best[5]
                out[key] = (float(best[8]), (float(x), float(y), float(z)))

        pairs, floor_links, links = self.pairs, self.floor_links, self._links
        near_obstacle = {name: links for name in self.obstacles}
        if broad_phase:
            margin = max(float(max_distance_m), 0.0)
            boxes = self._link_aabbs()
            pairs = [p for p, (a, b) in zip(self.pairs, self._pair_rows) if _near(boxes[a], boxes[b], margin)]
            floor_links = [f for f, r in zip(self.floor_links, self._floor_rows) if boxes[r][0][2] <= margin]
            for name, box in self._obstacle_aabb.items():
                near_obstacle[name] = [n for n, b in zip(links, boxes) if _near(b, box, margin)]
        for a, b, ia, ib in pairs:
            closest(f"{a}/{b}", bc.getClosestPoints(body, body, max_distance_m, ia, ib))
        for name, i in floor_links:
            closest(f"{name}/{FLOOR}", bc.getClosestPoints(body, self._floor, max_distance_m, i, -1))
        for obstacle, ob in self.obstacles.items():
            for name in near_obstacle[obstacle]:
                closest(f"{name}/{obstacle}", bc.getClosestPoints(body, ob, max_distance_m, self._index[name], -1))
        return out

    def contacts(self, tol_m: float = 0.0, broad_phase: bool = True) -> list[Contact]:
        """Every pair overlapping by more than ``tol_m``, deepest first."""
        found = []
        for key, (d, point) in self.distances(-tol_m, broad_phase).items():
            if -d > tol_m:
                body_a, body_b = key.split("/", 1)
                found.append(Contact(body_a, body_b, -d, point))
        return sorted(found, key=lambda c: -c.depth_m)


def _near(box_a, box_b, margin_m: float) -> bool:
    """Two AABBs ((lower), (upper)) closer than ``margin_m`` on every axis (or overlapping)."""
    (la, ha), (lb, hb) = box_a, box_b
    return (la[0] <= hb[0] + margin_m and lb[0] <= ha[0] + margin_m and la[1] <= hb[1] + margin_m
            and lb[1] <= ha[1] + margin_m and la[2] <= hb[2] + margin_m and lb[2] <= ha[2] + margin_m)
