"""The URDFs: generated from one source, the robot.md facts, an independent DH chain, PyBullet."""
import json
import math
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mmpc.model.robot import RobotModel
from mmpc.model.variants import VARIANTS, urdf_path
from mmpc.tools import urdf_gen

PI = math.pi
RNG = np.random.default_rng(2024)

# ---- robot.md, written here independently of tools/urdf_gen.py
DH = [(-PI / 2, 0, 0), (PI / 2, 0, 0), (-PI / 2, 0.045, 0.55), (PI / 2, -0.045, 0),
      (-PI / 2, 0, 0.30), (PI / 2, 0, 0), (-PI / 2, 0, 0.0609)]   # (alpha, a, d)
TOOL_PLATE_ALPHA = PI / 2
Q_LOWER = [-2.6, -1.985, -2.8, -0.9, -4.55, -1.5707, -3.0]
Q_UPPER = [2.6, 1.985, 2.8, PI, 1.25, PI / 2, 3.0]
EFFORT = [60, 60, 45, 20, 5, 5, 5]
MASSES = {"wam_link1": 10.7677, "wam_link2": 3.8749, "wam_link3": 1.8023, "wam_link4": 2.17266,
          "wam_link5": 0.35656, "wam_link6": 0.40916, "wam_link7": 0.07548, "wam_base": 9.97}
WHEEL_R = 0.127  # our choice (robot.md offers 0.127 or 0.11)
# J1 origin (the DH base frame) in base_link: paper = 0.509 m above ground; pedestal = WAM base at
# (0.139, 0, 0.272) plus 0.346 m to J1
J1_IN_BASE = {"paper": (0.139, 0.0, 0.509 - WHEEL_R), "pedestal": (0.139, 0.0, 0.272 + 0.346)}


def dh_fk(q, variant):
    """Standard DH: T = Rz(q) Tz(d) Tx(a) Rx(alpha), then the tool plate Rx(+pi/2)."""
    T = np.eye(4)
    T[:3, 3] = J1_IN_BASE[variant]
    for qi, (alpha, a, d) in zip(q, DH):
        ct, st, ca, sa = math.cos(qi), math.sin(qi), math.cos(alpha), math.sin(alpha)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                          [0, sa, ca, d], [0, 0, 0, 1]])
    c, s = math.cos(TOOL_PLATE_ALPHA), math.sin(TOOL_PLATE_ALPHA)
    T = T @ np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])
    return T[:3, 3], T[:3, :3]


def random_q(n):
    return RNG.uniform(Q_LOWER, Q_UPPER, size=(n, 7))


def test_checked_in_urdfs_equal_the_generator_output():
    assert urdf_gen.stale_files() == [], "run `python -m mmpc.tools.urdf_gen`"
    assert sorted(p.name for p in urdf_path().parent.glob("*.urdf")) == sorted(urdf_gen.OUTPUTS)


@pytest.mark.parametrize("variant", VARIANTS)
def test_urdf_fk_equals_independent_dh(variant):
    robot = RobotModel.load(variant)
    worst_p = worst_R = 0.0
    for q in random_q(200):
        p, R = robot.fk_base_ee(q)
        p_dh, R_dh = dh_fk(q, variant)
        worst_p, worst_R = max(worst_p, np.abs(p - p_dh).max()), max(worst_R, np.abs(R - R_dh).max())
    assert worst_p < 1e-9 and worst_R < 1e-9, (worst_p, worst_R)


def test_q_zero_is_straight_up_with_the_tool_parallel_to_the_wam_base():
    robot = RobotModel.load("paper")
    p, R = robot.fk_world_ee((0, 0, 0), np.zeros(7))
    assert np.allclose(R, np.eye(3), atol=1e-15)
    assert abs(p[2] - (0.509 + 0.55 + 0.30 + 0.0609)) < 1e-12   # robot.md: 1.4199 m
    assert robot.manipulability(np.zeros(7)) < 1e-20             # the straight-up singularity


@pytest.mark.parametrize("variant", VARIANTS)
def test_model_reads_limits_and_base_geometry_from_the_urdf(variant):
    robot = RobotModel.load(variant)
    assert robot.arm_joint_names == tuple(f"wam_j{i}" for i in range(1, 8))
    assert robot.wheel_joint_names == ("wheel_front_left_joint", "wheel_front_right_joint",
                                       "wheel_rear_right_joint", "wheel_rear_left_joint")
    assert np.allclose(robot.q_lower, Q_LOWER) and np.allclose(robot.q_upper, Q_UPPER)
    assert np.allclose(robot.qdot_max_rad_s, 0.5) and robot.omega_max_rad_s == 0.6
    assert np.allclose(robot.effort_limits, EFFORT)
    assert (robot.wheel_radius_m, robot.half_wheelbase_m, robot.half_track_m) == (WHEEL_R, 0.2225, 0.2045)
    assert robot.base_height_m == WHEEL_R
    k = 0.2225 + 0.2045
    assert np.allclose(robot.H, np.array([[1, -1, -k], [1, 1, k], [1, -1, k], [1, 1, -k]]) / WHEEL_R)


@pytest.mark.parametrize("path", sorted(urdf_gen.OUTPUTS))
def test_every_link_has_a_physical_inertial(path):
    root = ET.parse(urdf_path().parent / path).getroot()
    links = root.findall("link")
    assert links
    for link in links:
        inertial = link.find("inertial")
        assert inertial is not None, link.get("name")
        mass = float(inertial.find("mass").get("value"))
        inertia = inertial.find("inertia").attrib
        ixx, iyy, izz = (float(inertia[k]) for k in ("ixx", "iyy", "izz"))
        assert mass > 0 and min(ixx, iyy, izz) > 0
        assert ixx + iyy >= izz and iyy + izz >= ixx and ixx + izz >= iyy  # triangle inequality
        if link.get("name") in MASSES:
            assert mass == MASSES[link.get("name")]
    base_total = sum(float(ln.find("inertial/mass").get("value")) for ln in links
                     if ln.get("name") == "base_link" or ln.get("name").startswith("wheel_"))
    assert abs(base_total - 125.0) < 1e-9  # robot.md: base about 125 kg with its wheels


def test_planar_variant_has_the_base_joints():
    root = ET.parse(urdf_path("paper", planar=True)).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    assert [joints[n].get("type") for n in ("base_x_joint", "base_y_joint", "base_yaw_joint")] == \
        ["prismatic", "prismatic", "continuous"]
    assert joints["base_yaw_joint"].find("child").get("link") == "base_link"
    assert joints["base_x_joint"].find("origin").get("xyz") == f"0 0 {WHEEL_R}"


PYBULLET_PROBE = r"""
import json, sys
import pybullet as p
cfg = json.loads(sys.argv[1])
cid = p.connect(p.DIRECT)
out = {}
for name, job in cfg.items():
    body = p.loadURDF(job["path"], useFixedBase=True)
    index = {p.getJointInfo(body, i)[1].decode(): i for i in range(p.getNumJoints(body))}
    links = {p.getJointInfo(body, i)[12].decode(): i for i in range(p.getNumJoints(body))}
    poses = []
    for joints in job["configs"]:
        for j, v in joints.items():
            p.resetJointState(body, index[j], v)
        s = p.getLinkState(body, links["ee_link"], computeForwardKinematics=True)
        poses.append([list(s[4]), list(s[5])])
    out[name] = poses
print("RESULT " + json.dumps(out))
p.disconnect()
"""


def run_pybullet(cfg):
    """PyBullet in a subprocess: it prints warnings on the C-level stdout."""
    proc = subprocess.run([sys.executable, "-c", PYBULLET_PROBE, json.dumps(cfg)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    result = json.loads(next(ln for ln in lines if ln.startswith("RESULT "))[7:])
    return result, [ln for ln in lines if not ln.startswith("RESULT ")] + proc.stderr.splitlines()


def test_pybullet_loads_silently_and_agrees_with_pinocchio():
    from mmpc.model.pose import rot_from_quat

    cfg, expected = {}, {}
    for filename, (variant, planar) in urdf_gen.OUTPUTS.items():
        robot = RobotModel.load(variant)
        configs, exp = [], []
        for q in random_q(20):
            base = RNG.uniform([-3, -3, -PI], [3, 3, PI]) if planar else np.zeros(3)
            joints = dict(zip(robot.arm_joint_names, q.tolist()))
            if planar:
                joints.update(base_x_joint=base[0], base_y_joint=base[1], base_yaw_joint=base[2])
            configs.append(joints)
            p, R = robot.fk_world_ee(base, q)
            if not planar:  # fixed base: pybullet's world is base_link
                p, R = robot.fk_base_ee(q)
            exp.append((p, R))
        cfg[filename] = {"path": str(urdf_path(variant, planar)), "configs": configs}
        expected[filename] = exp
    result, chatter = run_pybullet(cfg)
    noisy = [ln for ln in chatter if any(w in ln.lower() for w in ("warn", "inertia", "error", "no inertial"))]
    assert noisy == [], noisy
    for filename, poses in result.items():
        for (p_pb, quat_pb), (p, R) in zip(poses, expected[filename]):
            assert np.abs(np.array(p_pb) - p).max() < 1e-6, filename
            assert np.abs(rot_from_quat(quat_pb) - R).max() < 1e-6, filename
