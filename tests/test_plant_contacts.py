"""The plant sees contacts (PyBullet DIRECT, no zenoh): the arm driven into the chassis and
into an obstacle is counted with the bodies named and the depth; the Table 1 starts are
contact-free; the check never changes the physics; obstacles are bodies of the stated shape.
"""
from __future__ import annotations

import numpy as np
import pytest

from mmpc.errors import ConfigError
from mmpc.model.obstacles import parse_obstacles
from mmpc.model.robot import cached_robot
from mmpc.model.scenarios import load_scenarios
from mmpc.model.variants import VARIANTS
from mmpc.plant.command import Command
from mmpc.plant.contacts import Contact, ContactChecker
from mmpc.plant.core import InitialState, PlantSim
from mmpc.plant.monitor import ConstraintMonitor
from mmpc.plant.params import PlantParams

START = InitialState.from_scenario(1)        # paper variant, arm up and slightly bent


def make(start: InitialState = START, variant: str = "paper", **params) -> PlantSim:
    return PlantSim(PlantParams(variant=variant, watchdog_s=60.0, **params), start, model=cached_robot(variant))


def drive(sim: PlantSim, qdot, seconds: float) -> None:
    """Hold arm speeds ``qdot`` (rad/s) for ``seconds`` of simulated time."""
    sim.submit(Command(sim.t_ns, sim.t_ns, (0.0, 0.0, 0.0), tuple(float(v) for v in qdot)))
    for _ in range(round(seconds / sim.dt_s)):
        sim.step()


def qdot(**joints: float) -> np.ndarray:
    """``qdot(j2=0.5)`` -> the 7 arm speeds."""
    v = np.zeros(7)
    for name, value in joints.items():
        v[int(name[1:]) - 1] = value
    return v


def test_arm_driven_into_the_chassis_is_a_contact_with_the_bodies_and_the_depth():
    with make() as sim:
        drive(sim, np.zeros(7), 0.5)
        assert sim.status()["violation.contact.steps"] == 0          # the start is clear
        drive(sim, qdot(j2=0.5, j4=0.5), 4.0)                         # shoulder forward, elbow folded
        assert sim.arm_q[1] > 1.7 and sim.arm_q[3] > 2.3, sim.arm_q
        st, pairs = sim.status(), sim.contact_status()
        upper_arm = sim.monitor.contact_pairs["base_link/wam_link3"]
        assert upper_arm.worst > 0.05 and upper_arm.episodes == 1
        assert pairs["base_link/wam_link3"] == pytest.approx(1e3 * upper_arm.worst, abs=1e-3)   # mm
        assert list(pairs) == sorted(pairs, key=lambda k: -pairs[k])                            # deepest first
        assert st["violation.contact.episodes"] == sum(v.episodes for v in sim.monitor.contact_pairs.values())
        assert st["violation.contact.worst_m"] == pytest.approx(max(v.worst for v in sim.monitor.contact_pairs.values()))
        assert st["violation.contact.time_s"] == pytest.approx(st["violation.contact.steps"] * sim.dt_s)
        # the depth is the true one: an independent checker (own client) at the plant's state agrees
        ref = ContactChecker.standalone("paper")
        try:
            ref.set_configuration(sim.arm_q, sim.base_pose)
            now = {c.pair: c.depth_m for c in ref.contacts(sim.params.contact_tol_m)}
        finally:
            ref.close()
        assert now["base_link/wam_link3"] == pytest.approx(upper_arm.worst, abs=2e-3)  # still there at the end
        assert now == pytest.approx({c.pair: c.depth_m for c in sim.contacts.contacts(sim.params.contact_tol_m)}, abs=1e-9)


def test_arm_driven_into_an_obstacle_sphere_names_it():
    bent = InitialState(START.x_m, START.y_m, START.yaw_rad, (0.0, 0.6, 0.0, 1.2, 0.0, 0.0, 0.0))
    with make(InitialState(bent.x_m, bent.y_m, bent.yaw_rad, (1.2, *bent.q_rad[1:]))) as probe:
        p_wrist = probe._link_frame(probe._link_index["wam_link5"])[0]     # the arm swung 1.2 rad about J1
    ball = {"name": "ball", "kind": "sphere", "center_world_m": p_wrist.tolist(), "size_m": [0.08]}
    with make(bent, obstacles=(ball,)) as sim:
        drive(sim, np.zeros(7), 0.2)
        assert sim.contact_status() == {}                       # 1.2 rad away: clear
        drive(sim, qdot(j1=0.5), 3.6)                           # swings through the ball
        assert sim.arm_q[0] > 1.7, sim.arm_q
        hits = {pair: mm for pair, mm in sim.contact_status().items() if pair.endswith("/ball")}
        assert hits and all(pair.startswith("wam_link") for pair in hits), sim.contact_status()
        assert max(hits.values()) > 50.0                        # mm: the wrist went through its middle
        assert all(sim.monitor.contact_pairs[pair].episodes == 1 for pair in hits), hits   # one pass each
        # out of the ball again at the end (q1 = 1.8 rad): the episode ended, the tally stays
        assert not any(c.body_b == "ball" for c in sim.contacts.contacts(sim.params.contact_tol_m))


def test_the_check_measures_only_the_physics_is_unchanged():
    """With obstacles in the arm's way and the check every step, every state is bit-identical to
    a run with no obstacle and no check: no contact force, no change of the solver."""
    ball = {"name": "ball", "kind": "sphere", "center_world_m": [START.x_m + 0.3, START.y_m, 1.0], "size_m": [0.3]}
    trace = {}
    for label, params in (("off", dict(contact_check_every_steps=0)),
                          ("on", dict(contact_check_every_steps=1, obstacles=(ball,)))):
        with make(**params) as sim:
            drive(sim, qdot(j2=0.5, j4=0.5, j1=0.2), 3.0)
            trace[label] = (sim.arm_q, sim.arm_qdot, sim.base_pose, sim.status())
    (q0, v0, b0, st_off), (q1, v1, b1, st_on) = trace["off"], trace["on"]
    assert np.array_equal(q0, q1) and np.array_equal(v0, v1) and np.array_equal(b0, b1)
    assert st_on["violation.contact.episodes"] >= 2                       # it did see the contacts ...
    assert not any(k.startswith("violation.contact") for k in st_off)    # ... which are not counted when off


def test_every_k_th_step_is_checked_and_time_counts_k_steps():
    with make(contact_check_every_steps=4) as sim:
        drive(sim, qdot(j2=0.5, j4=0.5), 4.0)
        st = sim.status()
        assert st["contacts.check_every_steps"] == 4
        assert 0 < st["violation.contact.steps"] <= sim.n_steps // 4
        assert st["violation.contact.time_s"] == pytest.approx(st["violation.contact.steps"] * 4 * sim.dt_s)


@pytest.mark.parametrize("variant", VARIANTS)
def test_standstill_at_every_stored_start_has_no_contact(variant):
    scenarios = load_scenarios(variant=variant)
    with make(InitialState.from_scenario(1, variant), variant=variant) as sim:
        for number in sorted(scenarios):
            sim.reset(InitialState.from_scenario(number, variant))
            drive(sim, np.zeros(7), 0.5)
            st = sim.status()
            assert st["violation.contact.steps"] == 0, f"{variant} scenario {number}: {sim.contact_status()}"
        assert sim.n_steps == round(0.5 / sim.dt_s)   # reset restarts time: the last run was checked too


def test_obstacle_bodies_have_their_shape_pose_and_are_replaced():
    obstacles = parse_obstacles([
        {"name": "table", "kind": "box", "center_world_m": [5.0, 0.0, 0.35], "size_m": [1.0, 0.2, 0.7],
         "yaw_rad": np.pi / 2},
        {"name": "pillar", "kind": "cylinder", "center_world_m": [0.0, 5.0, 1.0], "size_m": [0.1, 2.0]},
        {"name": "ball", "kind": "sphere", "center_world_m": [0.0, -5.0, 1.0], "size_m": [0.25]},
    ])
    with make() as sim:
        bc, n_bodies = sim._bc, sim._bc.getNumBodies()
        sim.set_obstacles(obstacles)
        assert bc.getNumBodies() == n_bodies + 3 and set(sim.contacts.obstacles) == {"table", "pillar", "ball"}
        extent = {name: np.subtract(*bc.getAABB(body, -1)[::-1]) for name, body in sim._obstacle_bodies.items()}
        lo_table = np.asarray(bc.getAABB(sim._obstacle_bodies["table"], -1)[0])
        margin = 0.01   # Bullet pads a shape's box by its collision margin
        np.testing.assert_allclose(extent["table"], [0.2, 1.0, 0.7], atol=margin)     # turned by 90 deg
        np.testing.assert_allclose(lo_table, [4.9, -0.5, 0.0], atol=margin)
        np.testing.assert_allclose(extent["pillar"], [0.2, 0.2, 2.0], atol=margin)    # upright
        np.testing.assert_allclose(extent["ball"], [0.5, 0.5, 0.5], atol=margin)
        # distances to the bodies are the obstacle's geometry: the tool (wam_link7) to a ball at its side
        sim.set_obstacles(parse_obstacles([{"name": "near", "kind": "sphere", "size_m": [0.1],
                                            "center_world_m": (sim.ee_pose()[0] + [0.0, 0.5, 0.0]).tolist()}]))
        assert bc.getNumBodies() == n_bodies + 1 and set(sim.contacts.obstacles) == {"near"}
        d = sim.contacts.distances(1.0)["wam_link7/near"][0]
        assert 0.3 < d < 0.4     # 0.5 m from the tool frame, minus the ball's 0.1 m and the tool's radius
        sim.set_obstacles(())
        assert bc.getNumBodies() == n_bodies and sim.contacts.obstacles == {}
        with pytest.raises(ConfigError, match="unique"):
            sim.set_obstacles(obstacles[:1] * 2)


def test_obstacle_params_are_validated_naming_the_key():
    with pytest.raises(ConfigError, match=r"obstacles\[ball\]\.size_m"):
        PlantParams(obstacles=({"name": "ball", "kind": "sphere", "center_world_m": [0, 0, 1], "size_m": [-1]},))
    with pytest.raises(ConfigError, match="contact_check_every_steps"):
        PlantParams(contact_check_every_steps=-1)
    with pytest.raises(ConfigError, match="contact_tol_m"):
        PlantParams(contact_tol_m=-0.1)


def test_broad_phase_finds_what_checking_every_pair_finds():
    """The plant's checker, with an obstacle, at random configurations: the same distances."""
    rng = np.random.default_rng(11)
    ball = {"name": "ball", "kind": "sphere", "center_world_m": [START.x_m + 0.4, 0.0, 0.9], "size_m": [0.2]}
    with make(obstacles=(ball,)) as sim:
        model = sim.model
        seen = 0
        for _ in range(60):
            q = rng.uniform(model.q_lower, model.q_upper)
            sim.reset(InitialState(START.x_m, START.y_m, float(rng.uniform(-np.pi, np.pi)), tuple(q)))
            for max_d in (-0.001, 0.0, 0.05):
                fast, full = sim.contacts.distances(max_d), sim.contacts.distances(max_d, broad_phase=False)
                assert fast == full, (q, max_d)
            seen += bool(sim.contacts.contacts(0.001))
        assert seen > 10   # random arms do meet the chassis, the floor and the ball


def test_monitor_counts_contact_episodes_per_pair():
    m = ConstraintMonitor(np.zeros(7), np.ones(7), np.ones(7), np.ones(1), None, None, 1e-3, 0.02, contacts_checked=True)
    a, b = Contact("base_link", "wam_link3", 0.01, (0, 0, 0)), Contact("wam_link7", "floor", 0.002, (0, 0, 0))
    b_deeper = Contact("wam_link7", "floor", 0.004, (0, 0, 0))
    for now in ([a], [a, b], [], [b], [b_deeper]):
        m.update_contacts(now)
    s = m.summary(0.01, {"contact": 0.01})
    assert s["violation.contact.steps"] == 4 and s["violation.contact.episodes"] == 3   # a once, b twice
    assert s["violation.contact.worst_m"] == pytest.approx(0.01)
    assert m.contact_pairs["wam_link7/floor"].episodes == 2 and m.contact_pairs["wam_link7/floor"].steps == 3
    assert m.contact_summary() == {"base_link/wam_link3": 10.0, "wam_link7/floor": 4.0}
