"""The obstacle scenarios through the whole stack (slow): the set reaches the planner and the plant;
with the OCP's collision rows they converge without contact, without them the plant sees the hit.

Needs the three parts of issue 13 together: the OCP's obstacle slots (``Nmpc.set_obstacles``,
``NmpcConfig.collision_avoidance``) and the plant's obstacle bodies (``PlantSim.set_obstacles``);
skipped, saying which is missing, on a checkout that lacks one.
"""
from __future__ import annotations

import dataclasses
import sys

import pytest

from helpers_e2e import final_errors, log_tail, plant_violation_episodes, read_log
from mmpc.msgs.obstacles import obstacles_from_markers
from mmpc.nmpc.config import NmpcConfig
from mmpc.nmpc.controller import Nmpc
from mmpc.paths import LAUNCH_DIR
from mmpc.plant.core import PlantSim
from mmpc.runtime.launch_file import load_launch_file
from mmpc.tools.scenarios import RunRequest, run_scenarios

pytestmark = pytest.mark.slow

FILES = ["obstacles_table.yaml", "obstacles_pillar.yaml", "obstacles_shelf.yaml"]
POS_TOL_M, ORI_TOL = 1e-3, 1e-5
_MISSING = [what for what, ok in (
    ("Nmpc.set_obstacles", hasattr(Nmpc, "set_obstacles")),
    ("NmpcConfig.collision_avoidance", "collision_avoidance" in {f.name for f in dataclasses.fields(NmpcConfig)}),
    ("PlantSim.set_obstacles", hasattr(PlantSim, "set_obstacles"))) if not ok]
needs_all_parts = pytest.mark.skipif(bool(_MISSING), reason=f"this checkout lacks {', '.join(_MISSING)} (issue 13)")


def contacts_by_pair(log) -> dict[str, float]:
    """The plant's last ``constraints`` status: ``"a/b"`` -> worst depth (mm) of each pair that touched."""
    last: dict[str, float] = {}
    for _, msg in log["/diagnostics"]:
        for st in msg.status:
            if st.name.endswith(": constraints"):
                last = {kv.key: float(kv.value) for kv in st.values if "/" in kv.key and not kv.key.startswith("violation.")}
    return last


def run(tmp_path, name: str, *extra_sets: str, time_limit_s: float = 180.0):
    (r,) = run_scenarios([RunRequest(name.removesuffix(".yaml"), LAUNCH_DIR / name)], tmp_path, mode="lockstep",
                         time_limit_s=time_limit_s, extra_sets=list(extra_sets), pos_tol_m=POS_TOL_M,
                         ori_tol=ORI_TOL, figures=False, progress=sys.stdout)
    assert r.summary is not None, f"{r.name}: {r.error}; launcher output:\n{log_tail(r.log)}"
    return r, read_log(r.mcap)


@needs_all_parts
@pytest.mark.parametrize("name", FILES)
def test_obstacle_scenario_avoids_its_obstacles(tmp_path, name):
    plan = load_launch_file(LAUNCH_DIR / name)
    r, log = run(tmp_path, name)
    why = f"{r.name}: {r.stop}; launcher output:\n{log_tail(r.log)}"
    # the launch file's set is the one the planner avoids and publishes for viewers
    (_, first), *_ = log["/obstacles/active"]
    assert obstacles_from_markers(first) == plan.obstacles, why
    # converged at the plant, and nothing touched on the way
    assert r.exit_code == 0 and r.stop.startswith("converged"), why
    e_p, e_theta = final_errors(log, plan.scenario["reference_pose_zyx"])
    assert e_p < POS_TOL_M and e_theta < ORI_TOL, f"{why}\nfinal |e_p| {e_p:.2e} m, E^theta {e_theta:.2e}"
    assert contacts_by_pair(log) == {}, why
    episodes = plant_violation_episodes(log)
    assert episodes and all(v == 0 for v in episodes.values()), f"{r.name}: {episodes}"


@needs_all_parts
def test_without_the_collision_rows_the_plant_sees_the_table_hit(tmp_path):
    """The check can fail: the same file, the OCP of the paper (no collision rows)."""
    r, log = run(tmp_path, "obstacles_table.yaml", "nodes.planner.params.nmpc.collision_avoidance=false",
                 time_limit_s=60.0)
    hits = {pair: mm for pair, mm in contacts_by_pair(log).items() if "table" in pair.split("/")}
    assert hits and max(hits.values()) > 10.0, f"{r.name}: contacts {contacts_by_pair(log)}\n{log_tail(r.log)}"
