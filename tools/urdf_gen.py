"""Writes the project's URDFs (urdf/*.urdf) from one spec: the robot.md numbers live here only.

    python -m mmpc.tools.urdf_gen            # rewrite urdf/*.urdf
    python -m mmpc.tools.urdf_gen --check    # exit 1 if a checked-in file differs

The robot: a Robotnik Summit-XLS mecanum base (``base_link``: the base's centre of rotation,
wheel radius r above the ground) carrying a Barrett WAM 7-DOF arm.

Kinematic convention of the arm. The URDF link ``wam_link{i}`` is the standard-DH frame
i-1 turned by q_i about its z axis; joint i+1 sits at ``Tz(d_i) Tx(a_i) Rx(alpha_i)`` in it,
so the chain base_link -> mount -> wam_base -> Tz(0.346) -> DH_1 ... DH_7 -> tool plate
Rx(+pi/2) is exactly libbarrett's, and ``ee_link`` (the tool frame) is parallel to
``wam_base`` at q = 0 (z up).

Variants (same source, see mmpc.model.variants): the arm's mounting height is a parameter.
``paper`` puts J1 0.509 m above the ground (the paper's implied geometry: its 1.42 m start
with the arm up and its z <= 1.43 m bound; the WAM base is sunk into the chassis, which no
real robot does); ``pedestal`` is the Waterloo robot's mount (WAM base at (0.139, 0, 0.272)
from base_link, J1 about 0.745 m up). Each has a planar twin for PyBullet in which
``world -> base_x_joint (prismatic x) -> base_y_joint (prismatic y) -> base_yaw_joint
(continuous, i.e. revolute without limits, z) -> base_link``, ``base_link`` r above ``world``.

Geometry is primitive (boxes, cylinders); every link has an ``<inertial>``: the mass from
robot.md, the inertia of the link's main shape (solid, uniform density) about its centre.
Shape sizes are this project's choice (not published), picked to look like the robot.
"""
from __future__ import annotations

import argparse
import math
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from mmpc.model.mecanum import wheel_positions
from mmpc.model.robot import urdf_attr
from mmpc.model.variants import VARIANTS, srdf_filename, urdf_filename
from mmpc.paths import URDF_DIR

PI = math.pi


# --------------------------------------------------------------------------- the facts
@dataclass(frozen=True)
class DHRow:
    """Standard DH row: T = Rz(q) Tz(d) Tx(a) Rx(alpha), joint angle offset zero."""
    alpha_rad: float
    a_m: float
    d_m: float


@dataclass(frozen=True)
class WamSpec:
    """Barrett WAM 7-DOF (robot.md: libbarrett wam7w.conf, the paper's limits)."""
    dh: tuple[DHRow, ...] = (
        DHRow(-PI / 2, 0.0, 0.0),
        DHRow(+PI / 2, 0.0, 0.0),
        DHRow(-PI / 2, 0.045, 0.55),
        DHRow(+PI / 2, -0.045, 0.0),
        DHRow(-PI / 2, 0.0, 0.30),
        DHRow(+PI / 2, 0.0, 0.0),
        DHRow(-PI / 2, 0.0, 0.0609),
    )
    tool_plate_alpha_rad: float = +PI / 2      # libbarrett's tool plate after joint 7
    j1_above_mount_face_m: float = 0.346       # J1 origin above the WAM base's mounting face
    # the paper's joint limits (Section 4; its "-2,6" is -2.6)
    q_lower_rad: tuple[float, ...] = (-2.6, -1.985, -2.8, -0.9, -4.55, -1.5707, -3.0)
    q_upper_rad: tuple[float, ...] = (2.6, 1.985, 2.8, PI, 1.25, PI / 2, 3.0)
    qdot_max_rad_s: float = 0.5                # the paper's joint speed limit
    effort_limits_nm: tuple[float, ...] = (60.0, 60.0, 45.0, 20.0, 5.0, 5.0, 5.0)
    link_masses_kg: tuple[float, ...] = (10.7677, 3.8749, 1.8023, 2.17266, 0.35656, 0.40916, 0.07548)
    base_mass_kg: float = 9.97


@dataclass(frozen=True)
class BaseSpec:
    """Robotnik Summit-XLS (robot.md). The wheel radius is chosen here, once: 0.127 m."""
    wheel_radius_m: float = 0.127              # Robotnik's description (some configs say 0.11)
    wheel_width_m: float = 0.087
    wheel_mass_kg: float = 6.5
    half_wheelbase_m: float = 0.2225           # l
    half_track_m: float = 0.2045               # w
    top_plate_above_base_link_m: float = 0.38
    # the chassis as the box it is (not published to the mm: the Summit-XLS's body, 0.72 m long
    # and 0.50 m wide over the wheels, from 5 cm above the ground to the top plate)
    chassis_length_m: float = 0.72
    chassis_width_m: float = 0.50
    chassis_ground_clearance_m: float = 0.05
    total_mass_kg: float = 125.0               # chassis + 4 wheels
    omega_max_rad_s: float = 0.6               # the paper's wheel speed limit
    wheel_effort_nm: float = 100.0             # not published: a generous motor torque


@dataclass(frozen=True)
class MountSpec:
    """Where the WAM base's mounting face sits in base_link (x, y forward/left; z from J1 height)."""
    name: str
    description: str
    x_m: float
    y_m: float
    j1_above_ground_m: float

    def z_in_base_link_m(self, wam: WamSpec, base: BaseSpec) -> float:
        return round(self.j1_above_ground_m - base.wheel_radius_m - wam.j1_above_mount_face_m, 12)


MOUNTS: dict[str, MountSpec] = {
    "paper": MountSpec("paper", "J1 0.509 m above the ground: the geometry the paper's Table 1 and "
                       "z <= 1.43 m bound imply (WAM pedestal left out)", 0.139, 0.0, 0.509),
    # Waterloo robot: WAM base at (0.139, 0, 0.272) from base_link -> J1 = 0.127 + 0.272 + 0.346
    "pedestal": MountSpec("pedestal", "the Waterloo robot's real mount: WAM base at (0.139, 0, 0.272) m "
                          "from base_link, J1 0.745 m above the ground", 0.139, 0.0, 0.127 + 0.272 + 0.346),
}
assert tuple(MOUNTS) == VARIANTS


@dataclass(frozen=True)
class RobotSpec:
    wam: WamSpec = field(default_factory=WamSpec)
    base: BaseSpec = field(default_factory=BaseSpec)


SPEC = RobotSpec()


# --------------------------------------------------------------------------- shapes
@dataclass(frozen=True)
class Shape:
    """A primitive in a link frame: ``box`` (size x, y, z) or ``cylinder`` (radius, length along z)."""
    kind: str
    dims: tuple[float, ...]
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def inertia_diag(self, mass_kg: float) -> tuple[float, float, float]:
        """Principal moments (kg m^2) of the solid shape about its centre, in its own axes."""
        if self.kind == "box":
            x, y, z = self.dims
            return (mass_kg * (y * y + z * z) / 12, mass_kg * (x * x + z * z) / 12, mass_kg * (x * x + y * y) / 12)
        r, length = self.dims
        side = mass_kg * (3 * r * r + length * length) / 12
        return (side, side, mass_kg * r * r / 2)


ALONG_Y = (PI / 2, 0.0, 0.0)   # turns a cylinder's z axis onto -y (a wheel, a horizontal axle)


def arm_shapes(wam: WamSpec) -> dict[str, Shape]:
    """Main shape of wam_base and wam_link1..7 in the URDF link frames described above: the
    inertia comes from it, and it is the link's visual and collision geometry too.

    Sizes are the real arm's, rounded (Barrett's drawings: upper arm and forearm tubes about
    9 and 8 cm across, the wrist housings about 9 cm). Each shape is placed so that no two
    bodies that are not neighbours in the chain overlap at q = 0 or at any stored start
    (tests/test_model_collision.py): the shoulder yaw housing (link 1) ends 9 cm under J1, so
    the upper arm (link 3, from 9 cm above J2 on) clears it over q2's whole range, and the
    forearm ends 6 cm before the wrist centre, so the wrist housings turn clear of it.
    """
    a4, d5, d7 = wam.dh[3].a_m, wam.dh[4].d_m, wam.dh[6].d_m
    d3 = wam.dh[2].d_m
    return {
        "wam_base": Shape("box", (0.24, 0.22, 0.22), (0.0, 0.0, 0.11)),
        "wam_link1": Shape("cylinder", (0.085, 0.11), (0.0, 0.0, -0.145)),   # shoulder yaw housing, under J1
        "wam_link2": Shape("cylinder", (0.08, 0.2)),                        # shoulder pitch, along J2
        "wam_link3": Shape("cylinder", (0.045, d3 - 0.09), (0.0, 0.0, (d3 + 0.09) / 2)),  # upper arm, up to J4
        # elbow + forearm: the forearm lies along J5's axis (-y here), from the J5 origin (a4, 0, 0)
        "wam_link4": Shape("cylinder", (0.04, 0.24), (a4, -0.12, 0.0), ALONG_Y),
        "wam_link5": Shape("cylinder", (0.04, 0.06), (0.0, 0.0, d5 - 0.06)),   # wrist yaw housing
        "wam_link6": Shape("cylinder", (0.04, 0.1)),                        # wrist pitch, along J6
        "wam_link7": Shape("cylinder", (0.04, 0.015), (0.0, 0.0, d7 - 0.0075)),  # tool plate
    }


def chassis_shape(base: BaseSpec) -> Shape:
    """The Summit-XLS body in base_link: a box from its ground clearance up to the top plate."""
    top = base.top_plate_above_base_link_m
    bottom = base.chassis_ground_clearance_m - base.wheel_radius_m
    return Shape("box", (base.chassis_length_m, base.chassis_width_m, round(top - bottom, 12)),
                 (0.0, 0.0, round((top + bottom) / 2, 12)))


#: Link pairs that are never checked for contact, besides neighbours in the chain (a joint
#: between them), per variant, with the reason: written to urdf/<name>.srdf (MoveIt's format).
#: ``paper``: J1 sits 2 mm above the top plate (0.509 m against 0.507 m above the ground), so
#: the WAM base and the shoulder housings (links 1 and 2) are inside the chassis whatever one
#: does: the paper's geometry sinks them into it. mmpc reads that as a recess in the top plate
#: that holds exactly those bodies (they only turn about J1 and J2, in place); every other arm
#: body meets the whole chassis box, the recess does not let the upper arm through.
#: ``pedestal``: nothing: the WAM base stands on the plate (its lower 0.108 m inside the
#: chassis box: the published mount, 0.272 m above base_link, is under the 0.38 m plate; it is
#: fixed to base_link, a neighbour).
DISABLED_PAIRS: dict[str, tuple[tuple[str, str, str], ...]] = {
    "paper": (("base_link", "wam_link1", "Recess"), ("base_link", "wam_link2", "Recess")),
    "pedestal": (),
}


# --------------------------------------------------------------------------- XML
def _num(x: float) -> str:
    """Shortest repr that round-trips (0.2225, 1.5707963267948966); -0.0 written as 0."""
    x = float(x)
    if x == 0.0:
        return "0"
    return str(int(x)) if x.is_integer() and abs(x) < 1e6 else repr(x)


def _vec(values) -> str:
    return " ".join(_num(v) for v in values)


class _Urdf:
    """Tiny builder over ElementTree so the output is deterministic."""

    def __init__(self, name: str, comment: str):
        self.root = ET.Element("robot", {"name": name})
        self.root.append(ET.Comment(comment))
        for mat, rgba in (("chassis", "0.25 0.25 0.28 1"), ("wheel", "0.08 0.08 0.08 1"),
                          ("wam", "0.82 0.82 0.85 1"), ("dummy", "0.5 0.5 0.5 1")):
            ET.SubElement(ET.SubElement(self.root, "material", {"name": mat}), "color", {"rgba": rgba})

    def link(self, name: str, mass_kg: float, shape: Shape | None, material: str,
             inertia: tuple[float, float, float] | None = None) -> None:
        link = ET.SubElement(self.root, "link", {"name": name})
        inertial = ET.SubElement(link, "inertial")
        xyz, rpy = (shape.xyz, shape.rpy) if shape else ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        ET.SubElement(inertial, "origin", {"xyz": _vec(xyz), "rpy": _vec(rpy)})
        ET.SubElement(inertial, "mass", {"value": _num(mass_kg)})
        if inertia is None:
            if shape is None:
                raise ValueError(f"link {name}: give its inertia or a shape to compute it from")
            inertia = shape.inertia_diag(mass_kg)
        ixx, iyy, izz = inertia
        ET.SubElement(inertial, "inertia", {"ixx": _num(ixx), "ixy": "0", "ixz": "0",
                                            "iyy": _num(iyy), "iyz": "0", "izz": _num(izz)})
        if shape is None:
            return
        for tag in ("visual", "collision"):
            el = ET.SubElement(link, tag)
            ET.SubElement(el, "origin", {"xyz": _vec(shape.xyz), "rpy": _vec(shape.rpy)})
            geom = ET.SubElement(el, "geometry")
            if shape.kind == "box":
                ET.SubElement(geom, "box", {"size": _vec(shape.dims)})
            else:
                ET.SubElement(geom, "cylinder", {"radius": _num(shape.dims[0]), "length": _num(shape.dims[1])})
            if tag == "visual":
                ET.SubElement(el, "material", {"name": material})

    def joint(self, name: str, kind: str, parent: str, child: str, xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0),
              axis=None, lower=None, upper=None, effort=None, velocity=None) -> None:
        j = ET.SubElement(self.root, "joint", {"name": name, "type": kind})
        ET.SubElement(j, "parent", {"link": parent})
        ET.SubElement(j, "child", {"link": child})
        ET.SubElement(j, "origin", {"xyz": _vec(xyz), "rpy": _vec(rpy)})
        if axis is not None:
            ET.SubElement(j, "axis", {"xyz": _vec(axis)})
        if velocity is not None:
            limit = {} if lower is None else {"lower": _num(lower), "upper": _num(upper)}
            limit.update({"effort": _num(effort), "velocity": _num(velocity)})
            ET.SubElement(j, "limit", limit)

    def text(self) -> str:
        ET.indent(self.root, space="  ")
        return '<?xml version="1.0"?>\n' + ET.tostring(self.root, encoding="unicode") + "\n"


DUMMY_MASS_KG = 0.01         # planar-joint links: light, with a small inertia so PyBullet is happy
DUMMY_INERTIA = (1e-5, 1e-5, 1e-5)


def urdf_text(variant: str = "paper", planar: bool = False, spec: RobotSpec = SPEC) -> str:
    """The URDF of ``variant``; ``planar`` adds world -> x -> y -> yaw joints above base_link."""
    wam, base, mount = spec.wam, spec.base, MOUNTS[variant]
    r = base.wheel_radius_m
    name = "mmpc" if variant == "paper" else f"mmpc_{variant}"
    u = _Urdf(name + ("_planar" if planar else ""),
              f" Generated by `python -m mmpc.tools.urdf_gen` (variant {variant!r}{', planar base' if planar else ''}): "
              f"do not edit. Mount: {mount.description}. Wheel radius r = {_num(r)} m; base_link is r above "
              "the ground and the base's centre of rotation. ")

    if planar:  # the base's planar motion as joints, for the simulator
        v_max = base.omega_max_rad_s * r                                   # one axis, wheels at omega_max
        yaw_rate_max = v_max / (base.half_wheelbase_m + base.half_track_m)  # turning only
        u.link("world", DUMMY_MASS_KG, None, "dummy", DUMMY_INERTIA)
        u.link("base_x_link", DUMMY_MASS_KG, None, "dummy", DUMMY_INERTIA)
        u.link("base_y_link", DUMMY_MASS_KG, None, "dummy", DUMMY_INERTIA)
        u.joint("base_x_joint", "prismatic", "world", "base_x_link", xyz=(0.0, 0.0, r), axis=(1, 0, 0),
                lower=-100.0, upper=100.0, effort=1e5, velocity=v_max)
        u.joint("base_y_joint", "prismatic", "base_x_link", "base_y_link", axis=(0, 1, 0),
                lower=-100.0, upper=100.0, effort=1e5, velocity=v_max)
        u.joint("base_yaw_joint", "continuous", "base_y_link", "base_link", axis=(0, 0, 1),
                effort=1e5, velocity=yaw_rate_max)

    # chassis: the body's box, from its ground clearance to the top plate (the wheels inside its footprint)
    u.link("base_link", base.total_mass_kg - 4 * base.wheel_mass_kg, chassis_shape(base), "chassis")
    wheel = Shape("cylinder", (r, base.wheel_width_m), rpy=ALONG_Y)
    for wheel_name, (x, y) in wheel_positions(base.half_wheelbase_m, base.half_track_m).items():
        u.link(f"wheel_{wheel_name}_link", base.wheel_mass_kg, wheel, "wheel")
        u.joint(f"wheel_{wheel_name}_joint", "continuous", "base_link", f"wheel_{wheel_name}_link",
                xyz=(x, y, 0.0), axis=(0, 1, 0), effort=base.wheel_effort_nm, velocity=base.omega_max_rad_s)

    shapes = arm_shapes(wam)
    u.link("wam_base", wam.base_mass_kg, shapes["wam_base"], "wam")
    u.joint("wam_mount_joint", "fixed", "base_link", "wam_base",
            xyz=(mount.x_m, mount.y_m, mount.z_in_base_link_m(wam, base)))
    parent, xyz, rpy = "wam_base", (0.0, 0.0, wam.j1_above_mount_face_m), (0.0, 0.0, 0.0)
    for i, row in enumerate(wam.dh):
        link = f"wam_link{i + 1}"
        u.link(link, wam.link_masses_kg[i], shapes[link], "wam")
        u.joint(f"wam_j{i + 1}", "revolute", parent, link, xyz=xyz, rpy=rpy, axis=(0, 0, 1),
                lower=wam.q_lower_rad[i], upper=wam.q_upper_rad[i],
                effort=wam.effort_limits_nm[i], velocity=wam.qdot_max_rad_s)
        parent, xyz, rpy = link, (row.a_m, 0.0, row.d_m), (row.alpha_rad, 0.0, 0.0)
    # DH_7 followed by the tool plate: Rx(alpha_7) Rx(+pi/2) = I for the WAM
    tool_rx = rpy[0] + wam.tool_plate_alpha_rad
    u.link("ee_link", DUMMY_MASS_KG / 10, None, "dummy", (1e-7, 1e-7, 1e-7))
    u.joint("ee_joint", "fixed", "wam_link7", "ee_link", xyz=xyz, rpy=(0.0 if abs(tool_rx) < 1e-15 else tool_rx, 0.0, 0.0))
    return u.text()


OUTPUTS: dict[str, tuple[str, bool]] = {
    urdf_filename(v, planar): (v, planar) for v in VARIANTS for planar in (False, True)
}


def srdf_text(variant: str = "paper", spec: RobotSpec = SPEC) -> str:
    """The variant's SRDF (MoveIt's format): the link pairs never checked for contact, i.e. the
    neighbours in the chain (``Adjacent``) and :data:`DISABLED_PAIRS` (with their reason)."""
    root = ET.fromstring(urdf_text(variant, False, spec))
    out = ET.Element("robot", {"name": urdf_attr(root, "name", "urdf <robot>")})
    out.append(ET.Comment(f" Generated by `python -m mmpc.tools.urdf_gen` (variant {variant!r}): do not edit. "
                          "Pairs of links that are never checked for contact; every other pair is. "))
    with_geometry = {ln.get("name") for ln in root.findall("link") if ln.find("collision") is not None}
    for j in root.findall("joint"):
        a, b = urdf_attr(j.find("parent"), "link", "urdf joint <parent>"), urdf_attr(j.find("child"), "link", "urdf joint <child>")
        if a in with_geometry and b in with_geometry:
            ET.SubElement(out, "disable_collisions", {"link1": a, "link2": b, "reason": "Adjacent"})
    for a, b, reason in DISABLED_PAIRS[variant]:
        ET.SubElement(out, "disable_collisions", {"link1": a, "link2": b, "reason": reason})
    ET.indent(out, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(out, encoding="unicode") + "\n"


def _all_files() -> dict[str, str]:
    """Every generated file: name -> text (the URDFs and one SRDF a variant)."""
    files = {f: urdf_text(v, p) for f, (v, p) in OUTPUTS.items()}
    files.update({srdf_filename(v): srdf_text(v) for v in VARIANTS})
    return files


def write_all(out_dir: Path = URDF_DIR) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for filename, text in _all_files().items():
        path = out_dir / filename
        path.write_text(text)
        paths.append(path)
    return paths


def stale_files(out_dir: Path = URDF_DIR) -> list[str]:
    """Checked-in files that differ from what the generator writes now."""
    return [f for f, text in _all_files().items() if not (out_dir / f).exists() or (out_dir / f).read_text() != text]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mmpc.tools.urdf_gen", description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="only check that urdf/*.urdf are up to date")
    parser.add_argument("--out", type=Path, default=URDF_DIR, help="output folder (default: urdf/)")
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_files(args.out)
        for f in stale:
            print(f"urdf_gen: {args.out / f} is out of date: run `python -m mmpc.tools.urdf_gen`", file=sys.stderr)
        return 1 if stale else 0
    for path in write_all(args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
