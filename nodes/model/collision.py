"""The robot's collision model, read from the URDF's ``<collision>`` shapes and the SRDF.

    col = CollisionModel.load("paper")
    col.checked_pairs                       # link pairs a contact between which is a violation
    C = col.sphere_centers_base(q)          # (n, 3): the arm's covering spheres in base_link
    c_sx = col.sphere_centers_base_sx(q_sx) # the same in CasADi, for the OCP

Two descriptions of one geometry, both from the URDF (``python -m mmpc.tools.urdf_gen``):

- **The shapes** (boxes and cylinders, exactly as in the URDF): what the plant checks for
  contact (PyBullet's closest points, ``mmpc.plant.contacts``) and what the tests measure.
- **Covering spheres** of every moving arm link: each cylinder of radius r and length L is
  covered by n spheres of radius rho = r + ``inflation_m`` on its axis, spaced so that the
  union contains the cylinder (a sphere at axial distance h = sqrt(rho^2 - r^2) from a rim
  still reaches it). The OCP keeps these spheres off the chassis, the floor, each other and
  the obstacles: a smooth distance per sphere (``mmpc.model.obstacles.signed_distance_sx``),
  conservative by construction (the spheres contain the shapes).

Pairs never checked are the SRDF's (``urdf/<name>.srdf``): neighbours in the chain and, in the
``paper`` variant, the shoulder in its recess (see ``mmpc.tools.urdf_gen.DISABLED_PAIRS``).
"""
from __future__ import annotations

import itertools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from mmpc.errors import ModelError
from mmpc.model.pose import rot_zyx
from mmpc.model.robot import BASE_FRAME, RobotModel, cached_robot, urdf_attr
from mmpc.model.symbolic import SymbolicKinematics, symbolic_kinematics
from mmpc.model.variants import DEFAULT_VARIANT, srdf_path

__all__ = ["Primitive", "Sphere", "CollisionModel", "collision_model", "INFLATION_M"]

#: Covering spheres are this much larger in radius than the cylinders they cover.
INFLATION_M = 0.015


@dataclass(frozen=True)
class Primitive:
    """One collision shape of a link, in the link's frame: ``box`` (full sizes x, y, z) or
    ``cylinder`` (radius, length along its own z)."""

    link: str
    kind: str
    size_m: tuple[float, ...]
    xyz_m: tuple[float, float, float]
    R_link_shape: np.ndarray


@dataclass(frozen=True)
class Sphere:
    """A covering sphere: centre in ``link``'s frame, radius."""

    link: str
    center_link_m: tuple[float, float, float]
    radius_m: float


def _floats(text: str | None, n: int, where: str) -> tuple[float, ...]:
    try:
        v = tuple(float(s) for s in (text or " ".join(["0"] * n)).split())
    except ValueError:
        raise ModelError(f"{where}: expected {n} numbers, got {text!r}") from None
    if len(v) != n:
        raise ModelError(f"{where}: expected {n} numbers, got {text!r}")
    return v


def _float3(text: str | None, where: str) -> tuple[float, float, float]:
    x, y, z = _floats(text, 3, where)
    return x, y, z


def _rpy_matrix(rpy: tuple[float, float, float]) -> np.ndarray:
    """URDF rpy: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll, pitch, yaw = rpy
    return rot_zyx(yaw, pitch, roll)


def read_primitives(urdf_text: str, where: str = "<urdf>") -> dict[str, list[Primitive]]:
    """Every link's collision shapes from URDF text (boxes and cylinders)."""
    root = ET.fromstring(urdf_text)
    out: dict[str, list[Primitive]] = {}
    for link in root.findall("link"):
        name = urdf_attr(link, "name", f"{where}: link")
        for col in link.findall("collision"):
            origin = col.find("origin")
            xyz = _float3(origin.get("xyz") if origin is not None else None, f"{where}: {name} collision origin")
            rpy = _float3(origin.get("rpy") if origin is not None else None, f"{where}: {name} collision origin")
            box, cyl = col.find("geometry/box"), col.find("geometry/cylinder")
            if box is not None:
                prim = Primitive(name, "box", _floats(box.get("size"), 3, f"{where}: {name} box"), xyz, _rpy_matrix(rpy))
            elif cyl is not None:
                size_m = (float(urdf_attr(cyl, "radius", f"{where}: {name} cylinder")),
                          float(urdf_attr(cyl, "length", f"{where}: {name} cylinder")))
                prim = Primitive(name, "cylinder", size_m, xyz, _rpy_matrix(rpy))
            else:
                raise ModelError(f"{where}: link {name}: only box and cylinder collision shapes are supported")
            out.setdefault(name, []).append(prim)
    return out


def read_disabled_pairs(srdf_text: str) -> dict[frozenset[str], str]:
    """The SRDF's ``disable_collisions`` pairs, with their reasons."""
    root = ET.fromstring(srdf_text)
    return {frozenset((urdf_attr(d, "link1", "srdf disable_collisions"), urdf_attr(d, "link2", "srdf disable_collisions"))):
            d.get("reason", "")
            for d in root.findall("disable_collisions")}


def covering_spheres(prim: Primitive, inflation_m: float) -> list[Sphere]:
    """Spheres of radius r + inflation on a cylinder's axis whose union contains it (module doc)."""
    if prim.kind != "cylinder":
        raise ModelError(f"covering spheres: link {prim.link}: only cylinders are covered (got a {prim.kind})")
    r, length = prim.size_m
    rho = r + inflation_m
    h = math.sqrt(rho * rho - r * r)
    axis = prim.R_link_shape[:, 2]
    centre = np.asarray(prim.xyz_m, float)
    if length <= 2 * h:
        offsets, rho = [0.0], math.hypot(r, length / 2)
    else:
        n = math.ceil((length - 2 * h) / (2 * h)) + 1
        offsets = list(np.linspace(-(length / 2 - h), length / 2 - h, n))
    centres = [centre + s * axis for s in offsets]
    return [Sphere(prim.link, (float(c[0]), float(c[1]), float(c[2])), float(rho)) for c in centres]


class CollisionModel:
    """The collision shapes, the pairs to check and the arm's covering spheres of one robot."""

    def __init__(self, robot: RobotModel, srdf_text: str, inflation_m: float = INFLATION_M,
                 kinematics: SymbolicKinematics | None = None):
        self.robot = robot
        self.variant = robot.variant
        self.inflation_m = float(inflation_m)
        self.primitives = read_primitives(robot.urdf_text, str(robot.urdf_path))
        self.disabled = read_disabled_pairs(srdf_text)
        links = sorted(self.primitives)
        self.checked_pairs: tuple[tuple[str, str], ...] = tuple(
            (a, b) for a, b in itertools.combinations(links, 2) if frozenset((a, b)) not in self.disabled)
        #: links that move with the arm joints (their pose depends on q)
        self.arm_links: tuple[str, ...] = tuple(f"wam_link{i}" for i in range(1, 8) if f"wam_link{i}" in self.primitives)
        #: links fixed to base_link (the wheels turn about their axes, which leaves their cylinders in place)
        self.base_links: tuple[str, ...] = tuple(n for n in links if n not in self.arm_links)
        spheres: list[Sphere] = []
        for link in self.arm_links:
            for prim in self.primitives[link]:
                spheres.extend(covering_spheres(prim, self.inflation_m))
        self.spheres: tuple[Sphere, ...] = tuple(spheres)
        self.sphere_links = np.array([s.link for s in self.spheres])
        self.sphere_radii_m = np.array([s.radius_m for s in self.spheres])
        self._kin = kinematics
        self._centers_fn: ca.Function | None = None

    @classmethod
    def load(cls, variant: str = DEFAULT_VARIANT, inflation_m: float = INFLATION_M) -> "CollisionModel":
        path = srdf_path(variant)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ModelError(f"{path}: cannot read the SRDF ({exc.strerror}); run `python -m mmpc.tools.urdf_gen`") from exc
        return cls(cached_robot(variant), text, inflation_m)

    # ------------------------------------------------------------------ the base's boxes
    def base_boxes(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(link, centre, full sizes) in base_link of every box fixed to the base (axis-aligned:
        the generator turns none of them)."""
        poses = self.robot.link_poses_base(np.zeros(7))
        out = []
        for link in self.base_links:
            p, R = poses[link]
            for prim in self.primitives[link]:
                if prim.kind == "box":
                    if not np.allclose(R @ prim.R_link_shape, np.eye(3)):
                        raise ModelError(f"collision model: box of {link} is turned in base_link; expected axis-aligned")
                    out.append((link, p + R @ np.asarray(prim.xyz_m), np.asarray(prim.size_m, float)))
        return out

    @property
    def chassis_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre, full sizes) of base_link's box in base_link: the chassis."""
        for link, c, size in self.base_boxes():
            if link == BASE_FRAME:
                return c, size
        raise ModelError("collision model: base_link has no collision box (the chassis)")

    @property
    def floor_z_base_m(self) -> float:
        """The ground plane's height in base_link (base_link is the wheel radius above it)."""
        return -float(self.robot.base_height_m)

    def footprint_circles(self, nx: int = 3, ny: int = 2) -> tuple[np.ndarray, float]:
        """(centres (nx*ny, 2) in base_link, radius): circles whose union covers the chassis'
        footprint, for obstacles that the base meets by its sides."""
        c, size = self.chassis_box
        dx, dy = size[0] / nx, size[1] / ny
        xs = c[0] - size[0] / 2 + dx * (np.arange(nx) + 0.5)
        ys = c[1] - size[1] / 2 + dy * (np.arange(ny) + 0.5)
        centres = np.array([(x, y) for x in xs for y in ys])
        return centres, float(math.hypot(dx / 2, dy / 2))

    # ------------------------------------------------------------------ sphere centres
    def sphere_centers_base(self, q) -> np.ndarray:
        """(n, 3): every covering sphere's centre in base_link at arm angles q (pinocchio)."""
        poses = self.robot.link_poses_base(q)
        return np.array([poses[s.link][0] + poses[s.link][1] @ np.asarray(s.center_link_m) for s in self.spheres])

    def sphere_centers_base_sx(self, q):
        """3 x n CasADi expression (or numbers) of the sphere centres in base_link at q (SX/MX/DM)."""
        if self._centers_fn is None:
            kin = self._kin or symbolic_kinematics(self.variant)
            cols = [kin.link_poses_base[s.link][0] + kin.link_poses_base[s.link][1] @ ca.DM(s.center_link_m)
                    for s in self.spheres]
            self._centers_fn = ca.Function("sphere_centers_base", [kin.q], [ca.horzcat(*cols)], ["q"], ["C"])
        return self._centers_fn(q)


@lru_cache(maxsize=None)
def collision_model(variant: str = DEFAULT_VARIANT) -> CollisionModel:
    """One shared CollisionModel per variant (default inflation)."""
    return CollisionModel.load(variant)
