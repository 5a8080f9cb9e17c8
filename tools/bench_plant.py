"""``mmpc bench --plant``: how fast the plant simulates, and what it costs beyond physics.

Two measurements, both in lockstep with a null controller (zero speeds answering every
control instant, so nothing but the plant and the wire is measured):

1. **core** (in process, no zenoh): ``PlantSim.step_period`` for ``--periods`` control
   periods. Reports the real-time factor (simulated s per wall s), the wall time per control
   period, and how it splits between PyBullet's ``stepSimulation``, the contact check and the
   plant's other work (motor targets, limits, sensors, constraint monitors), and the CPU time
   of this process (on a shared machine less disturbed than the wall time). Three cases, to
   show what the contact check costs: ``contact_check_every_steps`` 0 (off) and 1 (every step,
   the default) at the scenario's start, and 1 with the arm folded into the chassis (three
   pairs in contact every step, the end-effector box violated too: a worst case), run in turn
   ``--repeat`` times; each case's run of least CPU time is reported.
2. **node** (the plant as a real process, the null controller in this process over zenoh):
   the same run end to end. Reports the real-time factor and, per control period (from the
   plant's own loop statistics on its diagnostics): PyBullet's time, the plant's own step
   work, publishing, and the wait for the answer (one round trip through the router); the
   plant's overhead is the wall time per period minus PyBullet's.

Speed is measured here and reported, never asserted in tests.
"""
from __future__ import annotations

import argparse
import statistics
import time

__all__ = ["add_arguments", "run", "bench_core", "bench_node"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--periods", type=int, default=200,
                        help="control periods to simulate per measurement (default 200 = 30 s at tau 0.15 s)")
    parser.add_argument("--scenario", type=int, default=1, help="Table 1 scenario to start from (default 1)")
    parser.add_argument("--core-only", action="store_true", help="skip the measurement over zenoh")
    parser.add_argument("--repeat", type=int, default=3,
                        help="core: run the three cases in turn this many times, report each one's fastest "
                             "(on a shared machine the fastest run is the least disturbed; default 3)")


#: an arm folded into the chassis (shoulder forward, elbow folded): wam_link3, 6 and 7 in base_link
Q_FOLDED_RAD = (0.0, 1.9, 0.0, 2.5, 0.0, 0.0, 0.0)


def bench_core(periods: int, scenario: int = 1, contact_check_every_steps: int = 1,
               folded: bool = False) -> dict[str, float]:
    """Lockstep of the core alone with a null controller; times in seconds.

    ``folded``: start from the scenario's base pose with the arm folded into the chassis."""
    from mmpc.plant.command import Command
    from mmpc.plant.core import InitialState, PlantSim
    from mmpc.plant.params import PlantParams

    params = PlantParams(mode="lockstep", contact_check_every_steps=contact_check_every_steps)
    start = InitialState.from_scenario(scenario)
    if folded:
        start = InitialState(start.x_m, start.y_m, start.yaw_rad, Q_FOLDED_RAD)
    with PlantSim(params, start) as sim:
        zero_u, zero_q = (0.0, 0.0, 0.0), (0.0,) * len(sim.model.arm_joint_names)
        per_period = []
        cpu_start = time.process_time()
        t_start = time.perf_counter()
        for _ in range(periods):
            t0 = time.perf_counter()
            sim.submit(Command(sim.t_ns, sim.t_ns, zero_u, zero_q))
            sim.step_period()
            per_period.append(time.perf_counter() - t0)
        wall = time.perf_counter() - t_start
        cpu = time.process_time() - cpu_start
        physics, contact = sim.pybullet_wall_s, sim.contact_wall_s
        sim_s = periods * params.tau_s
        pairs = sim.contact_status()
        return {
            "contact_check_every_steps": contact_check_every_steps,
            "pairs_in_contact": len(pairs),
            "periods": periods,
            "sim_s": sim_s,
            "wall_s": wall,
            "real_time_factor": sim_s / wall,
            "cpu_s": cpu,   # this process's CPU time: less disturbed than the wall time by other load
            "real_time_factor_cpu": sim_s / cpu,
            "period_cpu_ms_mean": 1e3 * cpu / periods,
            "period_wall_ms_mean": 1e3 * statistics.fmean(per_period),
            "period_wall_ms_max": 1e3 * max(per_period),
            "pybullet_ms_per_period": 1e3 * physics / periods,
            "contact_check_ms_per_period": 1e3 * contact / periods,
            "contact_check_ms_per_call": 1e3 * contact / max(1, sim.n_steps // max(1, contact_check_every_steps))
            if contact_check_every_steps else 0.0,
            "plant_own_ms_per_period": 1e3 * (wall - physics - contact) / periods,
            "steps_per_period": params.steps_per_period,
        }


def bench_node(periods: int, scenario: int = 1, contact_check_every_steps: int = 1) -> dict[str, float]:
    """The plant as a process (``mmpc node plant --timing lockstep``), answered over zenoh.

    The null controller answers each joint state at once with zero speeds; the plant runs
    ``periods`` control periods and stops itself. Its own loop statistics (physics, publish
    and wait times) are read from its last diagnostics.
    """
    import tempfile
    from pathlib import Path

    from mmpc.msgs import codec, topics
    from mmpc.runtime.testing import RouterProcess, TestSession, diagnostics_values, start_node_process

    tau_s = 0.15
    logs = Path(tempfile.mkdtemp(prefix="mmpc-bench-plant-"))
    router = RouterProcess.start(log_path=logs / "router.log")
    try:
        with TestSession(router.endpoint, "benchplant") as s:
            inbox = s.subscribe("joint_states")
            s.subscribe("diagnostics")
            token = s.session.liveliness().declare_token(topics.node_token_key("bench", s.robot))
            plant = start_node_process("plant", endpoint=router.endpoint, robot=s.robot, timing="lockstep",
                                       params={"scenario": scenario, "tau_s": tau_s, "lockstep_wait_for": ["bench"],
                                               "stop_after_s": periods * tau_s,
                                               "contact_check_every_steps": contact_check_every_steps},
                                       log_path=logs / "plant.log")
            zero7 = [0.0] * 7
            n, t_first, t_last = 0, None, None
            while n <= periods:
                rx = inbox.recv(60.0)
                if rx is None:
                    raise RuntimeError(f"plant stopped answering after {n} periods:\n{plant.output()[-3000:]}")
                t_last = time.perf_counter()
                t_first = t_first or t_last
                s.publish("cmd", codec.new("mmpc_msgs/msg/Command", header=codec.header(rx.stamp_ns, "base_link"),
                                           state_stamp=codec.ns_to_time(rx.stamp_ns), base_twist=[0.0] * 3,
                                           joint_velocities=zero7))
                n += 1
            plant.popen.wait(30.0)
            stats = None
            for d in s.subscribe("diagnostics").drain():
                for st in d.msg.status:
                    if st.name.endswith(": drives"):
                        stats = diagnostics_values(st)
            token.undeclare()
            plant.stop()
    finally:
        router.stop()
    assert t_first is not None and t_last is not None  # the loop runs at least once (periods >= 0)
    wall = t_last - t_first
    out = {"contact_check_every_steps": contact_check_every_steps, "periods": periods, "sim_s": periods * tau_s,
           "wall_s": wall,
           "real_time_factor": periods * tau_s / wall, "period_wall_ms_mean": 1e3 * wall / periods}
    if stats is not None:
        k = float(stats["loop.periods"]) or 1.0
        pybullet_s, step_s = float(stats["timing.pybullet_wall_s"]), float(stats["loop.step_wall_s"])
        contact_s = float(stats["timing.contact_check_wall_s"])
        out["pybullet_ms_per_period"] = 1e3 * pybullet_s / k
        out["contact_check_ms_per_period"] = 1e3 * contact_s / k
        out["plant_own_step_ms_per_period"] = 1e3 * (step_s - pybullet_s - contact_s) / k
        out["plant_publish_ms_per_period"] = 1e3 * float(stats["loop.publish_wall_s"]) / k
        out["wait_for_answer_ms_per_period"] = 1e3 * float(stats["loop.wait_wall_s"]) / k
        out["plant_overhead_ms_per_period"] = out["period_wall_ms_mean"] - out["pybullet_ms_per_period"]
    return out


def _print(title: str, figures: dict[str, float]) -> None:
    print(title)
    for k, v in figures.items():
        print(f"  {k:34s} {v:10.3f}" if isinstance(v, float) else f"  {k:34s} {v:10d}")


def run(args: argparse.Namespace) -> int:
    cases = (("contact check off", 0, False), ("contact check every step", 1, False),
             ("contact check every step, arm folded into the chassis", 1, True))
    best: dict[str, dict[str, float]] = {}
    for _ in range(max(1, args.repeat)):   # interleaved, so that a load change hits every case alike
        for label, every, folded in cases:
            core = bench_core(args.periods, args.scenario, every, folded)
            if label not in best or core["cpu_s"] < best[label]["cpu_s"]:
                best[label] = core
    for label, *_ in cases:
        _print(f"plant core, lockstep, null controller ({args.periods} periods, PyBullet DIRECT), {label} "
               f"(fastest of {max(1, args.repeat)})", best[label])
    if not args.core_only:
        for every in (0, 1):
            node = bench_node(args.periods, args.scenario, every)
            _print(f"plant node over zenoh, lockstep, null controller in another process ({args.periods} periods), "
                   f"contact check {'every step' if every else 'off'}", node)
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    raise SystemExit(run(p.parse_args()))
