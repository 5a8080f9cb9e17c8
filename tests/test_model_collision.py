"""The collision model: true shapes without overlap at rest, covering spheres, the checker sees contacts."""
import numpy as np
import pytest

from mmpc.model.collision import collision_model
from mmpc.model.obstacles import parse_obstacles, signed_distance
from mmpc.model.scenarios import load_scenarios
from mmpc.model.variants import VARIANTS
from mmpc.plant.contacts import ContactChecker
from mmpc.errors import ConfigError


@pytest.fixture(scope="module", params=VARIANTS)
def checker(request):
    ch = ContactChecker.standalone(request.param)
    yield ch
    ch.close()


def test_no_contact_at_q0_and_at_every_stored_start(checker):
    variant = checker.collision.variant
    checker.set_configuration(np.zeros(7))
    assert checker.contacts() == [], f"{variant}: contact at q = 0"
    scenarios = load_scenarios(variant=variant)
    assert len(scenarios) == 8
    for number, s in scenarios.items():
        checker.set_configuration(s.initial_q, s.initial_base_pose)
        assert checker.contacts() == [], f"{variant} scenario {number}: contact at the stored start"


def test_arm_folded_onto_the_chassis_is_seen(checker):
    q = np.zeros(7)
    q[1], q[3] = 1.9, 2.5           # shoulder forward and down, elbow folded: the wrist meets the plate
    checker.set_configuration(q)
    found = {c.pair: c.depth_m for c in checker.contacts(tol_m=0.001)}
    assert found.get("base_link/wam_link7", 0.0) > 0.03, found


def test_floor_is_checked(checker):
    q = np.zeros(7)
    q[1], q[3] = 1.985, 0.0          # arm stretched forward, pointing 24 deg below the horizon
    checker.set_configuration(q, (0.0, 0.0, 0.0))
    d = checker.distances(1.0)
    assert any(k.endswith("/floor") for k in d)
    base_floor = d["base_link/floor"][0]
    assert base_floor == pytest.approx(0.05, abs=1e-6)    # the chassis' ground clearance


def test_srdf_disables_neighbours_and_the_paper_recess_only():
    paper, pedestal = collision_model("paper"), collision_model("pedestal")
    recess = {k for k, why in paper.disabled.items() if why == "Recess"}
    assert recess == {frozenset(("base_link", "wam_link1")), frozenset(("base_link", "wam_link2"))}
    assert all(why == "Adjacent" for why in pedestal.disabled.values())
    assert ("base_link", "wam_link3") in paper.checked_pairs


@pytest.mark.parametrize("variant", VARIANTS)
def test_spheres_contain_their_cylinders_and_match_the_symbolic_centres(variant):
    col = collision_model(variant)
    rng = np.random.default_rng(7)
    q = rng.uniform(col.robot.q_lower, col.robot.q_upper)
    np.testing.assert_allclose(np.asarray(col.sphere_centers_base_sx(q)).T, col.sphere_centers_base(q), atol=1e-12)
    # points on every cylinder's surface (rims included) lie in the union of that link's spheres
    for link in col.arm_links:
        mine = [s for s in col.spheres if s.link == link]
        for prim in col.primitives[link]:
            r, length = prim.size_m
            for _ in range(300):
                phi, z = rng.uniform(0, 2 * np.pi), rng.uniform(-length / 2, length / 2)
                p = np.asarray(prim.xyz_m) + prim.R_link_shape @ np.array([r * np.cos(phi), r * np.sin(phi), z])
                gap = min(np.linalg.norm(p - np.asarray(s.center_link_m)) - s.radius_m for s in mine)
                assert gap <= 1e-9, f"{link}: surface point {p} outside the covering spheres by {gap}"


def test_obstacles_parse_and_measure():
    obs = parse_obstacles([
        {"name": "table", "kind": "box", "center_world_m": [1.0, 0.0, 0.35], "size_m": [0.8, 1.2, 0.7]},
        {"name": "ball", "kind": "sphere", "center_world_m": [0, 2, 1], "size_m": [0.2]},
        {"name": "pillar", "kind": "cylinder", "center_world_m": [0, -1, 1], "size_m": [0.1, 2.0]},
    ], source="t.yaml")
    table, ball, pillar = obs
    assert signed_distance(table, [1.0, 0.0, 1.0]) == pytest.approx(0.3, abs=1e-5)   # 1e-6 m: the sqrt floor
    assert signed_distance(table, [1.0, 0.0, 0.35]) == pytest.approx(-0.35, abs=1e-5)
    assert signed_distance(ball, [0, 2, 1.5]) == pytest.approx(0.3, abs=1e-5)
    assert signed_distance(pillar, [0.3, -1, 1]) == pytest.approx(0.2, abs=1e-6)
    assert table.top_world_m == pytest.approx(0.7)
    for bad, match in (([{"name": "a", "kind": "cone", "center_world_m": [0, 0, 0], "size_m": [1]}], "kind"),
                       ([{"name": "a", "kind": "box", "center_world_m": [0, 0], "size_m": [1, 1, 1]}], "center_world_m"),
                       ([{"name": "a", "kind": "box", "center_world_m": [0, 0, 0], "size_m": [1, -1, 1]}], "size_m"),
                       ([{"name": "a", "kind": "sphere", "center_world_m": [0, 0, 0], "size_m": [1], "colour": 1}], "colour")):
        with pytest.raises(ConfigError, match=match):
            parse_obstacles(bad, source="t.yaml")
