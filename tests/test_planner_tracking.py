"""The planner's tracking hook (mmpc.planner.tracking) in PlannerCore, with a recording stand-in NMPC:
the preview or the moving point each period, errors against r(t_k), convergence after the end, a
goal that replaces the trajectory, and the launch-file and wire forms."""
from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from mmpc.errors import ConfigError
from mmpc.model.pose import rot_zyx
from mmpc.model.robot import cached_robot
from mmpc.model.trajectory import Trajectory
from mmpc.nmpc.controller import Preview
from mmpc.planner.core import PlannerCore, StateSnapshot
from mmpc.planner.params import PlannerParams
from mmpc.planner.tracking import TrackingParams

TAU_NS = 150_000_000
Q0 = [0.0, 0.6, 0.0, 1.9, 0.0, np.pi - 2.5, 0.0]
R_DOWN = rot_zyx(0.0, np.pi, 0.0)
SECTION = {"interpolation": "linear", "waypoints": [
    {"t_s": 0.0, "p_world_m": [0.7023, 0.0, 0.6632], "zyx_rad": [0.0, "pi", 0.0]},
    {"t_s": 3.0, "p_world_m": [0.7023, 0.3, 0.6632], "zyx_rad": [0.0, "pi", 0.0]}]}


class Recorder:
    """Answers zero and records the reference of each solve."""

    def __init__(self) -> None:
        self.references: list = []

    def solve(self, measured, reference):
        self.references.append(reference)
        n = 6
        return SimpleNamespace(u=np.zeros(3), qdot=np.zeros(7), fallback="none", solve_time_s=0.001, status=0,
                               status_text="ok", iterations=1, cost=0.0, backend="recorder",
                               predicted_p_world_ee=np.zeros((n, 3)), predicted_R_world_ee=np.tile(np.eye(3), (n, 1, 1)))


def core_with(preview=True, **changes) -> tuple[PlannerCore, Recorder]:
    params = replace(PlannerParams(trajectory=SECTION, tracking=TrackingParams(preview=preview)), **changes)
    rec = Recorder()
    return PlannerCore(params, controller=rec), rec


def state_at(stamp_ns: int, p=None) -> StateSnapshot:
    p_fk, R_fk = cached_robot("paper").fk_world_ee([0, 0, 0], Q0)
    return StateSnapshot.from_pose(stamp_ns, [0, 0, 0], Q0, p_fk if p is None else p, R_fk)


def test_the_preview_each_period_from_the_first_instant():
    core, rec = core_with(preview=True)
    assert core.goal.version == 0 and "trajectory" in core.goal.source
    np.testing.assert_allclose(core.goal.p_world_ee, [0.7023, 0.3, 0.6632])       # its last pose
    t0 = 10 * TAU_NS
    for k in range(3):
        core.step(state_at(t0 + k * TAU_NS), t0 + k * TAU_NS)
    ref = rec.references[2]
    assert isinstance(ref, Preview) and ref.p_world_ee.shape == (6, 3)
    t = 2 * 0.15 + 0.15 * np.arange(6)                                              # t_k + j tau, from the first instant
    np.testing.assert_allclose(ref.p_world_ee[:, 1], 0.1 * t, atol=1e-12)
    np.testing.assert_allclose(ref.R_world_ee[3], R_DOWN, atol=1e-12)


def test_no_preview_gives_the_moving_point_at_every_stage_and_errors_are_against_it():
    core, rec = core_with(preview=False)
    t0 = 0
    for k in range(5):
        step = core.step(state_at(t0 + k * TAU_NS), t0 + k * TAU_NS)
    ref = rec.references[-1]
    np.testing.assert_allclose(ref.p_world_ee[:, 1], 0.1 * 0.6, atol=1e-12)        # r(t_4) six times
    p_fk, _ = cached_robot("paper").fk_world_ee([0, 0, 0], Q0)
    assert step.position_error_m == pytest.approx(np.linalg.norm(p_fk - [0.7023, 0.06, 0.6632]), abs=1e-9)
    assert not step.converged


def test_convergence_waits_for_the_end_then_the_last_pose_is_the_goal():
    core, rec = core_with()
    p_end = np.array([0.7023, 0.3, 0.6632])
    p_fk, _ = cached_robot("paper").fk_world_ee([0, 0, 0], Q0)
    converged_at = None
    for k in range(60):                 # the robot "is" on the trajectory at every instant (errors zero)
        t = k * 0.15
        p = p_fk + (np.array([0.7023, min(0.1 * t, 0.3), 0.6632]) - [0.7023, 0.0, 0.6632])
        step = core.step(state_at(k * TAU_NS, p=p), k * TAU_NS)
        if step.newly_converged:
            converged_at = t
    assert converged_at is not None and converged_at >= 3.0 + core.params.convergence.hold_s - 1e-9
    assert isinstance(rec.references[-1], Preview)
    np.testing.assert_allclose(rec.references[-1].p_world_ee[0], p_end, atol=1e-12)   # held after the end


def test_a_goal_replaces_the_trajectory():
    core, rec = core_with()
    core.step(state_at(0), 0)
    v = core.set_reference([1.0, 0.0, 0.8], R_world_ee=np.eye(3))
    assert v.accepted and core.tracking.trajectory is None
    core.step(state_at(TAU_NS), TAU_NS)
    p, R = rec.references[-1]
    np.testing.assert_allclose(p, [1.0, 0.0, 0.8])


def test_a_trajectory_from_the_topic_replaces_the_goal_and_is_announced():
    core, rec = core_with(trajectory=None)
    traj = Trajectory.from_mapping(SECTION)
    v = core.set_trajectory(traj, t0_ns=2 * TAU_NS)
    assert v.accepted and core.goal.version == 1
    core.step(state_at(3 * TAU_NS), 3 * TAU_NS)
    np.testing.assert_allclose(rec.references[-1].p_world_ee[0, 1], 0.1 * 0.15, atol=1e-12)  # t = 1 tau after its t0
    stamps, P, R = core.tracking.take_announcement()
    assert stamps[0] == 2 * TAU_NS and stamps[-1] == 2 * TAU_NS + 3_000_000_000
    np.testing.assert_allclose(P[-1], [0.7023, 0.3, 0.6632])
    assert core.tracking.take_announcement() is None       # once


def test_a_trajectory_outside_the_box_is_refused_by_the_params():
    bad = {"waypoints": [dict(SECTION["waypoints"][0]), {**SECTION["waypoints"][1], "p_world_m": [0.7, 0.3, 0.3]}]}
    with pytest.raises(ConfigError, match=r"planner param 'trajectory': leaves the OCP's end-effector box .* z=0\.\d+ m not in"):
        PlannerParams(trajectory=bad)
    with pytest.raises(ConfigError, match="beyond the .* m/s any posture can give within U"):
        PlannerParams(trajectory={"waypoints": [SECTION["waypoints"][0],
                                                {**SECTION["waypoints"][1], "t_s": 0.05, "p_world_m": [2.0, 0.3, 0.66]}]})
