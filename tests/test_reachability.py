"""The reachability study (mmpc.tools.reachability): its IK, its exact verification, its verdicts."""
from __future__ import annotations

import numpy as np
import pytest

from mmpc.model.robot import cached_robot
from mmpc.model.scenarios import load_scenarios
from mmpc.plant.contacts import ContactChecker
from mmpc.tools.reachability import ORI_TOL, POS_TOL_M, ReachabilityStudy, markdown_table, parse_pose


@pytest.fixture(scope="module")
def paper():
    s = ReachabilityStudy("paper")
    yield s
    s.close()


def _exact_check(variant, p_goal, R_goal, pose, threshold):
    """An independent judgement of a pose: pinocchio FK, det(J J^T), a fresh PyBullet checker."""
    robot = cached_robot(variant)
    p, R = robot.fk_world_ee(pose.base_pose, pose.q)
    assert np.linalg.norm(p - p_goal) < POS_TOL_M
    assert 3 - np.trace(R @ R_goal.T) < ORI_TOL
    assert robot.manipulability(pose.q) >= threshold
    assert robot.within_limits(pose.q)
    checker = ContactChecker.standalone(variant)
    try:
        checker.set_configuration(pose.q, base_pose=pose.base_pose)
        assert checker.contacts(tol_m=0.0) == []
    finally:
        checker.close()


def test_a_tool_down_goal_of_table1_is_reachable_without_contact(paper):
    sc = load_scenarios()[5]
    r = paper.study(sc.p_ref, sc.reference_pose_zyx[3:], seeds=8, rng_seed=5)
    assert r.found and r.hits >= 1 and r.closest is None
    _exact_check("paper", sc.p_ref, sc.R_ref, r.best, paper.threshold)


def test_a_goal_beyond_reach_has_a_closest_miss_that_keeps_the_constraints(paper):
    # 1.42 m up with the tool pointing down: the wrist would have to be above the arm's full reach
    p, zyx = np.array([0.3, 0.2, 1.42]), np.array([0.0, np.pi, 0.0])
    r = paper.study(p, zyx, seeds=6, rng_seed=1)
    assert not r.found and r.best is None and r.closest is not None
    c = r.closest
    assert c.position_error_m > 0.1            # far off: the miss is measured, not rounded away
    assert c.contacts == [] and c.manipulability >= paper.threshold
    assert cached_robot("paper").within_limits(c.q, tol_rad=1e-6)


def test_the_study_is_seeded(paper):
    sc = load_scenarios()[4]
    a = paper.study(sc.p_ref, sc.reference_pose_zyx[3:], seeds=3, rng_seed=11)
    b = paper.study(sc.p_ref, sc.reference_pose_zyx[3:], seeds=3, rng_seed=11)
    assert a.hits == b.hits and np.allclose(a.best.q if a.found else a.closest.q, b.best.q if b.found else b.closest.q)


@pytest.mark.parametrize("variant", ["paper", "pedestal"])
def test_the_contact_rows_admit_every_table1_start_and_forbid_a_folded_arm(variant):
    import casadi as ca

    study = ReachabilityStudy(variant)
    try:
        q = ca.SX.sym("q", 7)
        rows = ca.Function("rows", [q], [ca.vertcat(*study.ik.contact_rows(q, ca.DM([0, 0, 0.127]), ca.DM.eye(3), 0.0))])
        for sc in load_scenarios(variant=variant).values():
            assert float(ca.mmin(rows(sc.initial_q))) > 0.0, f"{variant} scenario {sc.id}'s start violates a contact row"
        folded = np.array([0.0, 1.9, 0.0, 3.0, 0.0, 0.0, 0.0])   # shoulder forward, elbow fully bent: into the chassis
        checker = ContactChecker.standalone(variant)
        try:
            checker.set_configuration(folded)
            assert checker.contacts(tol_m=0.0), "the folded arm should touch the chassis"
        finally:
            checker.close()
        assert float(ca.mmin(rows(folded))) < 0.0   # the spheres contain the shapes: a contact is a violated row
    finally:
        study.close()


def test_without_contact_constraints_more_is_reachable():
    # Table 1's scenario 7 (tool up, 0.5 m): the paper's model reaches it; whether contact-free is the study's question
    sc = load_scenarios()[7]
    kin = ReachabilityStudy("paper", collision=False)
    try:
        r = kin.study(sc.p_ref, sc.reference_pose_zyx[3:], seeds=10, rng_seed=7)
    finally:
        kin.close()
    assert r.found
    pose = r.best
    p, R = cached_robot("paper").fk_world_ee(pose.base_pose, pose.q)
    assert np.linalg.norm(p - sc.p_ref) < POS_TOL_M and pose.manipulability >= kin.threshold


def test_markdown_table_and_pose_parsing(paper):
    sc = load_scenarios()[5]
    r = paper.study(sc.p_ref, sc.reference_pose_zyx[3:], seeds=2, rng_seed=3)
    text = markdown_table([(5, r)])
    assert text.splitlines()[0].startswith("| scenario | variant |") and "| 5 | paper |" in text
    p, zyx = parse_pose(["0", "0", "0.5", "pi", "0", "-pi/2"])
    assert np.allclose(p, [0, 0, 0.5]) and np.allclose(zyx, [np.pi, 0, -np.pi / 2])
