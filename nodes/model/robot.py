"""The robot model every node shares: loaded from the URDF with pinocchio, nothing hard-coded.

    robot = RobotModel.load("paper")           # or "pedestal"
    p_base_ee, R_base_ee = robot.fk_base_ee(q)
    p_world_ee, R_world_ee = robot.fk_world_ee((x_m, y_m, yaw_rad), q)
    J = robot.jacobian_base(q)                 # 6x7, rows (v, w), base_link axes, at the ee origin

Frames: ``world`` (inertial, z up from the ground), ``base_link`` (base centre of rotation,
``base_height_m`` = wheel radius above the ground), ``ee_link`` (tool frame). The base pose
``(x_m, y_m, yaw_rad)`` places base_link at ``(x, y, base_height_m)`` turned by Rz(yaw).

Everything is read from the URDF: the arm joints (the revolute joints from base_link to
ee_link), their limits, speed limits (``velocity``) and torque limits (``effort``), the four
wheel joints ``wheel_<name>_joint`` (names in mecanum.WHEEL_ORDER), their speed limit, the
wheel radius (the wheel links' cylinder) and l, w (the wheel joints' origins).
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from mmpc.errors import ModelError
from mmpc.model.frames import BASE_FRAME, EE_FRAME
from mmpc.model.mecanum import WHEEL_ORDER, wheel_map
from mmpc.model.pose import rot_z
from mmpc.model.variants import DEFAULT_VARIANT, check_variant, urdf_path

__all__ = ["RobotModel", "base_transform", "EE_FRAME", "BASE_FRAME"]



def base_transform(base_pose, base_height_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(p_world_base, R_world_base) of the base pose (x_m, y_m, yaw_rad), eq. (1)'s R_b^I."""
    x, y, yaw = _as_vector(base_pose, 3, "base pose (x_m, y_m, yaw_rad)")
    return np.array([x, y, base_height_m]), rot_z(yaw)


def _as_vector(values, n: int, what: str) -> np.ndarray:
    try:
        v = np.asarray(values, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{what}: expected {n} numbers, got {values!r}") from exc
    if v.size != n:
        raise ModelError(f"{what}: expected {n} numbers, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise ModelError(f"{what}: expected finite numbers, got {v.tolist()}")
    return v


def urdf_attr(elem: ET.Element | None, attr: str, where: str) -> str:
    """The attribute ``attr`` of a URDF/SRDF element, else ModelError (a missing element or attribute)."""
    value = None if elem is None else elem.get(attr)
    if value is None:
        raise ModelError(f"{where}: expected an attribute {attr!r}")
    return value


def _floats(text: str | None, n: int, where: str) -> np.ndarray:
    try:
        v = np.array([float(s) for s in (text or "").split()])
    except ValueError as exc:
        raise ModelError(f"{where}: expected {n} numbers, got {text!r}") from exc
    if v.size != n:
        raise ModelError(f"{where}: expected {n} numbers, got {text!r}")
    return v


@dataclass(eq=False)
class RobotModel:
    """Kinematics of the 10-DOF mobile manipulator from one URDF (see module docstring)."""

    urdf_path: Path
    urdf_text: str
    variant: str
    arm_joint_names: tuple[str, ...]
    wheel_joint_names: tuple[str, ...]
    q_lower: np.ndarray
    q_upper: np.ndarray
    qdot_max_rad_s: np.ndarray
    effort_limits: np.ndarray
    omega_max_rad_s: float
    wheel_radius_m: float
    half_wheelbase_m: float
    half_track_m: float
    base_height_m: float
    H: np.ndarray
    model: pin.Model = field(repr=False)       # arm only (wheels locked): nq = nv = 7
    full_model: pin.Model = field(repr=False)  # with the wheel joints, for every link's pose

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, variant: str = DEFAULT_VARIANT, path: str | Path | None = None) -> "RobotModel":
        """Load the checked-in URDF of ``variant`` ("paper" or "pedestal"), or the file ``path``."""
        path = Path(path) if path is not None else urdf_path(check_variant(variant))
        try:
            text = path.read_text()
        except OSError as exc:
            raise ModelError(f"{path}: cannot read the URDF ({exc.strerror}); run `python -m mmpc.tools.urdf_gen`") from exc
        return cls.from_urdf_text(text, path=path, variant=variant)

    @classmethod
    def from_urdf_text(cls, text: str, path: Path | None = None, variant: str = "custom") -> "RobotModel":
        where = str(path) if path else "<urdf>"
        try:
            root = ET.fromstring(text)
        except ET.ParseError as exc:
            raise ModelError(f"{where}: not valid XML ({exc})") from exc
        joints = {urdf_attr(j, "name", f"{where}: joint"): j for j in root.findall("joint")}
        links = {urdf_attr(ln, "name", f"{where}: link"): ln for ln in root.findall("link")}
        if BASE_FRAME not in links or EE_FRAME not in links:
            raise ModelError(f"{where}: expected links {BASE_FRAME!r} and {EE_FRAME!r}")

        # the arm: revolute joints on the chain base_link -> ee_link, in chain order
        parent_joint = {urdf_attr(j.find("child"), "link", f"{where}: joint {n} <child>"): j for n, j in joints.items()}
        chain: list[ET.Element] = []
        link = EE_FRAME
        while link != BASE_FRAME:
            if link not in parent_joint:
                raise ModelError(f"{where}: link {link!r} is not connected to {BASE_FRAME!r}")
            j = parent_joint[link]
            chain.append(j)
            link = urdf_attr(j.find("parent"), "link", f"{where}: joint {j.get('name')} <parent>")
        arm = tuple(urdf_attr(j, "name", f"{where}: joint") for j in reversed(chain) if j.get("type") == "revolute")
        if len(arm) != 7:
            raise ModelError(f"{where}: expected 7 revolute joints from {BASE_FRAME} to {EE_FRAME}, found {len(arm)}")

        # the wheels: wheel_<name>_joint in WHEEL_ORDER (the rows of H, eq. 2)
        wheels = tuple(f"wheel_{name}_joint" for name in WHEEL_ORDER)
        origins: list[np.ndarray] = []
        radii: list[float] = []
        for name in wheels:
            wheel = joints.get(name)
            parent = wheel.find("parent") if wheel is not None else None
            if wheel is None or wheel.get("type") != "continuous" or parent is None or parent.get("link") != BASE_FRAME:
                raise ModelError(f"{where}: expected a continuous joint {name!r} on {BASE_FRAME}")
            origin = wheel.find("origin")
            xyz = _floats(origin.get("xyz") if origin is not None else "0 0 0", 3, f"{where}: joint {name} origin")
            origins.append(xyz)
            child = urdf_attr(wheel.find("child"), "link", f"{where}: joint {name} <child>")
            cyl = links[child].find("collision/geometry/cylinder") if child in links else None
            if cyl is None:
                raise ModelError(f"{where}: wheel link of {name!r} needs a collision cylinder (its radius is the wheel's)")
            radii.append(float(urdf_attr(cyl, "radius", f"{where}: wheel link of {name!r} <cylinder>")))
        xy = np.array(origins)
        l_m, w_m, r_m = float(np.mean(np.abs(xy[:, 0]))), float(np.mean(np.abs(xy[:, 1]))), float(radii[0])
        expected_signs = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]])  # WHEEL_ORDER
        if (not np.allclose(np.abs(xy[:, :2]), [l_m, w_m], atol=1e-9) or not np.allclose(radii, r_m)
                or not np.array_equal(np.sign(xy[:, :2]), expected_signs) or not np.allclose(xy[:, 2], xy[0, 2])):
            raise ModelError(f"{where}: wheel joints must sit at (+-l, +-w, z) in {', '.join(WHEEL_ORDER)} "
                             f"order with one radius, got origins {xy.tolist()} and radii {radii}")

        try:
            full = pin.buildModelFromXML(text)
        except (RuntimeError, ValueError) as exc:
            raise ModelError(f"{where}: pinocchio cannot build the model ({exc})") from exc
        wheel_ids = [full.getJointId(n) for n in wheels]
        arm_model = pin.buildReducedModel(full, wheel_ids, pin.neutral(full))
        if tuple(arm_model.names)[1:] != arm:
            raise ModelError(f"{where}: pinocchio's arm joints {tuple(arm_model.names)[1:]} differ from the chain {arm}")
        omega_max = float(min(full.velocityLimit[full.joints[i].idx_v] for i in wheel_ids))
        return cls(
            urdf_path=Path(path) if path else Path(where), urdf_text=text, variant=variant,
            arm_joint_names=arm, wheel_joint_names=wheels,
            q_lower=np.array(arm_model.lowerPositionLimit), q_upper=np.array(arm_model.upperPositionLimit),
            qdot_max_rad_s=np.array(arm_model.velocityLimit), effort_limits=np.array(arm_model.effortLimit),
            omega_max_rad_s=omega_max, wheel_radius_m=r_m, half_wheelbase_m=l_m, half_track_m=w_m,
            base_height_m=r_m - float(xy[0, 2]), H=wheel_map(r_m, l_m, w_m),
            model=arm_model, full_model=full,
        )

    def __post_init__(self) -> None:
        self._data = self.model.createData()
        self._full_data = self.full_model.createData()
        self.ee_frame_id = self.model.getFrameId(EE_FRAME)

    # ------------------------------------------------------------------ inputs
    def check_q(self, q) -> np.ndarray:
        """q as a float array of 7 finite numbers, else ModelError."""
        return _as_vector(q, 7, "arm joint angles q (rad)")

    def within_limits(self, q, tol_rad: float = 0.0) -> bool:
        q = self.check_q(q)
        return bool(np.all(q >= self.q_lower - tol_rad) and np.all(q <= self.q_upper + tol_rad))

    # ------------------------------------------------------------------ kinematics
    def fk_base_ee(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(p_base_ee, R_base_ee): the tool frame in base_link (arm mount included)."""
        pin.framesForwardKinematics(self.model, self._data, self.check_q(q))
        M = self._data.oMf[self.ee_frame_id]
        return M.translation.copy(), M.rotation.copy()

    def fk_world_ee(self, base_pose, q) -> tuple[np.ndarray, np.ndarray]:
        """(p_world_ee, R_world_ee) for the base pose (x_m, y_m, yaw_rad) and arm angles q."""
        p_world_base, R_world_base = base_transform(base_pose, self.base_height_m)
        p_base_ee, R_base_ee = self.fk_base_ee(q)
        return p_world_base + R_world_base @ p_base_ee, R_world_base @ R_base_ee

    def jacobian_base(self, q) -> np.ndarray:
        """6x7 geometric Jacobian at the ee origin, rows (linear, angular), base_link axes."""
        q = self.check_q(q)
        return pin.computeFrameJacobian(self.model, self._data, q, self.ee_frame_id,
                                        pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).copy()

    def manipulability(self, q) -> float:
        """det(J J^T) of the 6x7 geometric Jacobian (robot.md item 1: the intent of eq. 15e)."""
        J = self.jacobian_base(q)
        return float(np.linalg.det(J @ J.T))

    def link_poses_base(self, q, wheel_angles_rad=None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Every link's (p, R) in base_link; wheels at ``wheel_angles_rad`` (WHEEL_ORDER, default 0)."""
        q = self.check_q(q)
        wheels = np.zeros(4) if wheel_angles_rad is None else _as_vector(wheel_angles_rad, 4, "wheel angles (rad)")
        m = self.full_model
        q_full = pin.neutral(m)
        for name, angle in zip(self.arm_joint_names, q):
            q_full[m.joints[m.getJointId(name)].idx_q] = angle
        for name, angle in zip(self.wheel_joint_names, wheels):  # continuous joints: (cos, sin)
            i = m.joints[m.getJointId(name)].idx_q
            q_full[i:i + 2] = np.cos(angle), np.sin(angle)
        pin.framesForwardKinematics(m, self._full_data, q_full)
        return {f.name: (self._full_data.oMf[k].translation.copy(), self._full_data.oMf[k].rotation.copy())
                for k, f in enumerate(m.frames) if f.type == pin.FrameType.BODY}

    def link_parents(self) -> dict[str, str]:
        """link -> parent link, from the URDF (for /tf trees)."""
        root = ET.fromstring(self.urdf_text)
        return {urdf_attr(j.find("child"), "link", "urdf joint <child>"): urdf_attr(j.find("parent"), "link", "urdf joint <parent>")
                for j in root.findall("joint")}

    def mount_transform(self) -> tuple[np.ndarray, np.ndarray]:
        """(p, R) of wam_base in base_link, from the URDF."""
        k = self.model.getFrameId("wam_base")
        pin.framesForwardKinematics(self.model, self._data, np.zeros(7))
        M = self._data.oMf[k]
        return M.translation.copy(), M.rotation.copy()


@lru_cache(maxsize=None)
def cached_robot(variant: str = DEFAULT_VARIANT) -> RobotModel:
    """One shared RobotModel per variant (do not mutate it)."""
    return RobotModel.load(variant)
