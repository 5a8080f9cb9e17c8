"""``mmpc bench --planner``: the planner's state-to-command latency over zenoh, in realtime mode.

The planner runs as a real process (``mmpc node planner``, realtime timing) behind ``mmpc
router``; this process stands in for the estimator and the plant. It integrates the exact
kinematics under the command it holds (eq. 1 and q + tau qdot, forward kinematics from the
URDF) and publishes ``robot_state`` snapshots stamped with the wall clock, at the estimator's
rate in the real stack (one a joint state: ``--stream-hz``, default the plant's
``joint_state_rate_hz``), or one a control period (``--stream-hz 0``, the planner idle in
between). The planner answers one snapshot a period; the command it sends (matched by
``state_stamp``) is held from its arrival here: a closed loop of one Table 1 scenario, so the
solves are those of a real run.

Per period it records the latency from the publication of the snapshot the command answers
(the attachment's source timestamp) to the command's arrival here, and the solve time the
planner reports on ``solver_stats`` for the same state. The figure of interest is their
difference, the planner's and the wire's overhead: median and p99 (target: within 0.5 ms of
the solve).

``--stack``: the real stack instead (``launch_configs/realtime.yaml``: router, plant,
estimator, planner, logger; scenario 1 to convergence, in real time), read back from its MCAP
log and the plant's diagnostics: the whole loop's latency (a joint state's stamp to the
arrival of the command answering it at the plant, the plant's own figure), the estimator's
share (joint-state stamp to the snapshot's publication, per snapshot) and the solve (per
command); the planner's state-to-command overhead is estimated as the loop's median minus
the estimator's and the solve's.

**The wire's floor, side by side.** An ``echo`` node (the same node runtime, no work) runs
beside the planner on the same router; once a period, half-way between two control instants,
this process sends it a Command and times the answer: the same two hops through the router
(snapshot in, command out) at the same cadence, without the planner. ``overhead - floor`` is
what the planner itself adds.

Speed is measured here and reported, never asserted in tests.
"""
from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from mmpc.model import frames

__all__ = ["add_arguments", "run", "bench_latency"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--periods", type=int, default=200, help="control periods to measure (default 200 = 30 s)")
    parser.add_argument("--scenario", type=int, default=1, help="Table 1 scenario to run (default 1)")
    parser.add_argument("--backend", default=None, help="NMPC backend (default: the NmpcConfig default)")
    parser.add_argument("--poll-s", type=float, default=None,
                        help="the planner's idle sleep between polls, s (default: the runtime's)")
    parser.add_argument("--stream-hz", type=float, default=None,
                        help="snapshots a second, as the estimator sends them (default: the plant's joint_state_rate_hz); "
                             "0: one a control period, the planner idle in between")
    parser.add_argument("--timing", choices=["realtime", "lockstep"], default="realtime",
                        help="realtime (default): paced by the wall clock; lockstep: one snapshot a period back to "
                             "back on simulated time (the planner never idles: the warm path)")
    parser.add_argument("--warmup", type=int, default=5, help="first periods not counted (default 5)")
    parser.add_argument("--stack", action="store_true",
                        help="measure the real stack (launch_configs/realtime.yaml, scenario 1 to convergence) instead")
    parser.add_argument("--lockstep-vs-inprocess", action="store_true",
                        help="instead: --scenario's shipped launch file through the lockstep stack and the same "
                             "NMPC in the in-process loop, one after the other: the solve times side by side")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="--lockstep-vs-inprocess: launch-file override (as `mmpc launch --set`; repeatable)")
    parser.add_argument("--out", default=None, help="--stack: where the run's log goes (default: a temporary folder)")
    parser.add_argument("--core", action="store_true",
                        help="instead: the planner's Python before the command's put, in process (bench_planner_core; "
                             "with --compare REV, --rounds N)")
    parser.add_argument("--compare", metavar="REV", default=None, help="--core: also measure the tree at git revision REV")
    parser.add_argument("--rounds", type=int, default=5, help="--core: rounds a tree, alternating (default 5)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def _integrate(robot, base_pose, q, u, qdot, tau_s: float, substeps: int = 30):
    """The held command's true motion over tau: eq. (1) integrated finely, q + tau qdot (clipped to limits)."""
    x, y, yaw = (float(v) for v in base_pose)
    h = tau_s / substeps
    for _ in range(substeps):
        c, s = math.cos(yaw + 0.5 * h * u[2]), math.sin(yaw + 0.5 * h * u[2])
        x, y, yaw = x + h * (c * u[0] - s * u[1]), y + h * (s * u[0] + c * u[1]), yaw + h * u[2]
    q = np.clip(np.asarray(q, float) + tau_s * np.asarray(qdot, float), robot.q_lower, robot.q_upper)
    return np.array([x, y, yaw]), q


def _state_msg(robot, stamp_ns: int, base_pose, q):
    from mmpc.model.pose import vec9
    from mmpc.msgs import codec

    p, R = robot.fk_world_ee(base_pose, q)
    return codec.new("mmpc_msgs/msg/RobotState", header=codec.header(stamp_ns, frames.ODOM_FRAME),
                     base_pose=np.asarray(base_pose, float), base_covariance=np.zeros(9), q=np.asarray(q, float),
                     qdot=np.zeros(7), p_world_ee=p, theta_world_ee=vec9(R))


def bench_latency(periods: int = 200, scenario: int = 1, backend: str | None = None, poll_s: float | None = None,
                  warmup: int = 5, timing: str = "realtime", stream_hz: float | None = None) -> dict:
    """Run the closed loop against the planner process; figures in ms (see the module docstring).

    ``timing="lockstep"``: one snapshot a period back to back (this process publishes ``clock``
    and the snapshot at k tau of simulated time and the next one as soon as the command is in):
    the planner never idles, which shows the warm path without the wake-up after a sleep.
    """
    from mmpc.model.robot import cached_robot
    from mmpc.model.scenarios import load_scenarios
    from mmpc.msgs import codec
    from mmpc.nmpc.config import NmpcConfig
    from mmpc.plant.params import PlantParams
    from mmpc.runtime.testing import RouterProcess, TestSession, start_node_process

    robot = cached_robot("paper")
    s = load_scenarios()[scenario]
    tau_s = NmpcConfig().tau_s
    lockstep = timing == "lockstep"
    if stream_hz is None:
        stream_hz = PlantParams().joint_state_rate_hz
    per_period = 1 if lockstep or stream_hz <= 0 else max(1, round(tau_s * stream_hz))
    dt_s = tau_s / per_period
    params: dict = {"scenario": scenario}
    if backend:
        params["nmpc"] = {"backend": backend}
    extra = ["--poll-s", str(poll_s)] if poll_s is not None else []
    logs = Path(tempfile.mkdtemp(prefix="mmpc-bench-planner-"))
    router = RouterProcess.start(log_path=logs / "router.log")
    rows: list[tuple[int, float, float]] = []  # (state stamp ns, latency ms, wire ms)
    floor_ms: list[float] = []
    t_ready = time.perf_counter()
    try:
        with TestSession(router.endpoint, "benchplanner") as sess:
            cmd_in, stats_in = sess.subscribe("cmd"), sess.subscribe("solver_stats")
            cmd_wake = cmd_in.wake
            assert cmd_wake is not None  # TestSession.subscribe gives every inbox its wake event
            diag_in, pong_in = sess.subscribe("diagnostics"), sess.subscribe("bench/pong")
            planner = start_node_process("planner", endpoint=router.endpoint, robot=sess.robot, params=params,
                                         timing=timing, extra_args=extra, log_path=logs / "planner.log")
            echo = start_node_process("echo", endpoint=router.endpoint, robot=sess.robot, extra_args=extra,
                                      log_path=logs / "echo.log")
            try:
                planner.wait_ready(sess, 900.0)
                echo.wait_ready(sess, 60.0)
                ready_s = time.perf_counter() - t_ready
                base, q = np.asarray(s.initial_base_pose, float), np.asarray(s.initial_q, float)
                u, qdot = np.zeros(3), np.zeros(7)
                published: dict[int, int] = {}  # snapshot stamp -> its publication (source timestamp), ns
                solve_by_stamp: dict[int, tuple[float, int]] = {}
                ping = codec.new("mmpc_msgs/msg/Command", header=codec.header(0, frames.BASE_FRAME))
                answered = 0  # commands received
                ticks_since_cmd = 0  # snapshots sent since the last command arrived
                t_tick = time.monotonic()

                def take_commands() -> None:
                    nonlocal u, qdot, answered, ticks_since_cmd
                    for rx in cmd_in.drain():
                        stamp = codec.time_to_ns(rx.msg.state_stamp)
                        if stamp not in published:
                            continue
                        answered += 1
                        ticks_since_cmd = 0
                        u, qdot = np.asarray(rx.msg.base_twist, float), np.asarray(rx.msg.joint_velocities, float)
                        if answered > warmup:
                            rows.append((stamp, (rx.receive_ns - published[stamp]) * 1e-6,
                                         (rx.receive_ns - rx.source_timestamp_ns) * 1e-6))

                def sleep_until(t: float, done=lambda: False) -> bool:
                    """Sleep on the command inbox's doorbell (no busy polling stealing the 2 cores from the
                    planner), taking commands as they come, until ``done()`` (True) or the time ``t`` (False)."""
                    while True:
                        take_commands()
                        if done():
                            return True
                        left = t - time.monotonic()
                        if left <= 0:
                            return False
                        cmd_wake.wait(min(0.05, left))
                        cmd_wake.clear()

                while answered < periods + warmup:
                    if lockstep:
                        stamp = (answered + 1) * round(tau_s * 1e9)
                        sess.publish("clock", codec.new("rosgraph_msgs/msg/Clock", clock=codec.ns_to_time(stamp)))
                    else:
                        stamp = time.time_ns()
                    want = answered + 1
                    published[stamp] = sess.publish("robot_state", _state_msg(robot, stamp, base, q)).source_timestamp_ns
                    if per_period == 1 and not sleep_until(time.monotonic() + 10.0, lambda: answered >= want):
                        raise RuntimeError(f"no command for the state at {stamp} ns:\n{planner.output()[-3000:]}")
                    if not lockstep and ticks_since_cmd == per_period // 2:
                        # the floor: half-way between two control instants, the planner idle
                        sleep_until(t_tick + 0.5 * dt_s)
                        rtt = _echo_round_trip_ms(sess, pong_in, ping, len(floor_ms))
                        if rtt is not None and answered > warmup:
                            floor_ms.append(rtt)
                    ticks_since_cmd += 1
                    base, q = _integrate(robot, base, q, u, qdot, dt_s)
                    for st in stats_in.drain():
                        solve_by_stamp[codec.time_to_ns(st.msg.state_stamp)] = (st.msg.solve_time_s * 1e3,
                                                                                 int(st.msg.fallback))
                    t_tick += dt_s
                    if not lockstep:
                        sleep_until(t_tick)
                time.sleep(0.2)
                for st in stats_in.drain():
                    solve_by_stamp[codec.time_to_ns(st.msg.state_stamp)] = (st.msg.solve_time_s * 1e3, int(st.msg.fallback))
                node_figures = _planner_latency_figures(diag_in)
            finally:
                echo.stop()
                planner.stop()
    finally:
        router.stop()
    matched = [(lat, *solve_by_stamp[stamp], out) for stamp, lat, out in rows if stamp in solve_by_stamp]
    lat = np.array([m[0] for m in matched])
    solve = np.array([m[1] for m in matched])
    wire_out = np.array([m[3] for m in matched])
    over = lat - solve
    floor = np.array(floor_ms) if floor_ms else np.array([math.nan])

    def fig(a):
        return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(np.max(a))}

    return {"periods": len(matched), "timing": timing, "scenario": scenario, "backend": backend or NmpcConfig().backend,
            "stream_hz": 0.0 if per_period == 1 else per_period / tau_s,
            "planner_poll_s": poll_s, "ready_s": ready_s,
            "fallbacks": int(sum(1 for m in matched if m[2] != 0)),
            "latency_ms": fig(lat), "solve_ms": fig(solve), "overhead_ms": fig(over), "wire_out_ms": fig(wire_out),
            "floor_ms": fig(floor), "floor_samples": len(floor_ms),
            "overhead_minus_floor_median_ms": float(np.median(over) - np.median(floor)),
            "planner_reports_us": node_figures}


def bench_stack(out: Path | None = None) -> dict:
    """The real stack in real time (see the module docstring); figures in ms."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from mmpc.msgs import codec, topics
    from mmpc.paths import LAUNCH_DIR
    from mmpc.runtime.testing import diagnostics_values as values_of
    from mmpc.tools.scenarios import RunRequest, run_scenarios

    out = Path(out) if out else Path(tempfile.mkdtemp(prefix="mmpc-bench-stack-"))
    (r,) = run_scenarios([RunRequest("realtime", LAUNCH_DIR / "realtime.yaml")], out, figures=False)
    if r.exit_code != 0:
        raise RuntimeError(f"the realtime run failed ({r.stop}); its log: {r.log}")
    name = {t: topics.topic(t).ros_name for t in ("robot_state", "solver_stats", "diagnostics")}
    estimator_ms, solve_ms, loop = [], [], {}
    with open(r.mcap, "rb") as f:
        for _, channel, message, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=list(name.values())):
            if channel.topic == name["robot_state"]:
                estimator_ms.append((message.publish_time - codec.time_to_ns(msg.header.stamp)) * 1e-6)
            elif channel.topic == name["solver_stats"]:
                solve_ms.append(msg.solve_time_s * 1e3)
            else:
                for st in msg.status:
                    v = values_of(st)
                    if st.name.endswith(": drives") and "state_to_command_arrival_us_p50" in v:
                        loop = {"median": float(v["state_to_command_arrival_us_p50"]) * 1e-3,
                                "p99": float(v["state_to_command_arrival_us_p99"]) * 1e-3}
    if not loop or not solve_ms:
        raise RuntimeError(f"{r.mcap}: no loop latency in the plant's diagnostics, or no solver_stats")

    def fig(a):
        return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(np.max(a))}

    est, solve = fig(estimator_ms), fig(solve_ms)
    return {"mcap": str(r.mcap), "stop": r.stop, "commands": len(solve_ms), "loop_ms": loop, "estimator_ms": est,
            "solve_ms": solve, "planner_overhead_estimate_ms": loop["median"] - est["median"] - solve["median"]}


def solve_times_from_mcap(path: str | Path) -> np.ndarray:
    """Every ``solver_stats.solve_time_s`` of a run's log, s."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from mmpc.msgs import topics

    name = topics.topic("solver_stats").ros_name
    with open(path, "rb") as f:
        return np.array([msg.solve_time_s for _, _, _, msg in
                         make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[name])])


def bench_lockstep_vs_inprocess(scenario: int, sets: Sequence[str] = (), out: Path | None = None) -> dict:
    """The solve inside the lockstep stack against the same NMPC in-process (ms, one run each, back to back).

    Both use the planner's NmpcConfig from the scenario's launch file (with ``sets``) without the
    wall-clock budgets, as the lockstep planner builds it; the in-process loop is the exact
    kinematic plant (mmpc.nmpc.closed_loop), so its states differ from the stack's (PyBullet,
    sensor noise) a little: the medians are comparable, not solve by solve."""
    import dataclasses

    from mmpc.model.robot import cached_robot
    from mmpc.model.scenarios import load_scenarios
    from mmpc.nmpc import Nmpc
    from mmpc.nmpc.closed_loop import run_scenario
    from mmpc import config
    from mmpc.planner.params import PlannerParams
    from mmpc.runtime.launch_file import load_launch_file
    from mmpc.tools.scenarios import RunRequest, run_scenarios, scenario_file

    path = scenario_file(scenario)
    plan = load_launch_file(path, overrides=config.parse_set(list(sets)))
    (planner,) = [n for n in plan.nodes if n.kind == "planner"]
    params = config.from_dict(PlannerParams, planner.params, source=f"{path}: planner")
    nmpc_cfg = dataclasses.replace(params.nmpc, time_budget_s=None, rti_iteration_budget_s=None)
    robot = cached_robot(params.variant)
    nmpc = Nmpc(robot, nmpc_cfg)
    sc = load_scenarios(variant=robot.variant)[scenario]
    (plant,) = [n for n in plan.nodes if n.kind == "plant"]
    t_limit = float(plant.params.get("stop_after_s", 180.0))
    r = run_scenario(sc, nmpc, t_max_s=t_limit, hold_s=1.0)
    inproc = r.solve_time_s
    del nmpc
    out = Path(out) if out else Path(tempfile.mkdtemp(prefix="mmpc-bench-lockstep-"))
    (run,) = run_scenarios([RunRequest(f"scenario_{scenario}", path)], out, mode="lockstep", extra_sets=list(sets),
                           figures=False)
    stack = solve_times_from_mcap(run.mcap)

    def fig(a):
        a = np.asarray(a) * 1e3
        return {"n": int(a.size), "median": float(np.median(a)), "mean": float(np.mean(a)),
                "p99": float(np.percentile(a, 99)), "max": float(np.max(a))}

    st, ip = fig(stack), fig(inproc)
    return {"scenario": scenario, "sets": list(sets), "stack_ms": st, "inprocess_ms": ip, "mcap": str(run.mcap),
            "stop": run.stop, "ratio_median": st["median"] / ip["median"], "ratio_p99": st["p99"] / ip["p99"]}


def _echo_round_trip_ms(sess, pong_in, ping, n: int, timeout_s: float = 5.0) -> float | None:
    """A Command to the echo node and back (put -> answer received, wall clocks of this process), ms."""
    ping.joint_velocities[0] = float(n)
    sent_ns = sess.publish("bench/ping", ping).source_timestamp_ns
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for rx in pong_in.drain():
            if rx.msg.joint_velocities[0] == n:
                return (rx.receive_ns - sent_ns) * 1e-6
        pong_in.wake.wait(0.05)
        pong_in.wake.clear()
    return None


def _planner_latency_figures(diag_in) -> dict[str, float]:
    """The planner's own latency figures from its latest ``planner: solver`` diagnostics status."""
    from mmpc.runtime.testing import diagnostics_values

    time.sleep(1.2)  # one more diagnostics period
    out: dict[str, float] = {}
    for rx in diag_in.drain():
        for st in rx.msg.status:
            if st.name.endswith(": solver"):
                v = diagnostics_values(st)
                out = {k: float(v[k]) for k in v if k.startswith(("state_wire_in_us", "state_to_command_minus_solve_us"))}
    return out


def run(args: argparse.Namespace) -> int:
    if args.core:
        from mmpc.tools import bench_planner_core
        return bench_planner_core.run(args)
    if args.stack:
        return _run_stack(args)
    if args.lockstep_vs_inprocess:
        out = bench_lockstep_vs_inprocess(args.scenario, args.set, args.out)
        if args.json:
            print(json.dumps(out, indent=2))
            return 0
        print(f"solve times, scenario {out['scenario']} ({' '.join(out['sets']) or 'the shipped launch file'}): "
              f"lockstep stack ({out['stop']}) vs the same NMPC in-process")
        print(f"  {'ms':12s} {'n':>6s} {'median':>8s} {'mean':>8s} {'p99':>8s} {'max':>8s}")
        for label, key in (("stack", "stack_ms"), ("in-process", "inprocess_ms")):
            f = out[key]
            print(f"  {label:12s} {f['n']:6d} {f['median']:8.3f} {f['mean']:8.3f} {f['p99']:8.3f} {f['max']:8.3f}")
        print(f"  ratio stack / in-process: median {out['ratio_median']:.3f}, p99 {out['ratio_p99']:.3f};  "
              f"log: {out['mcap']}")
        return 0
    out = bench_latency(args.periods, args.scenario, args.backend, args.poll_s, args.warmup, args.timing, args.stream_hz)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    stream = f"snapshots at {out['stream_hz']:g} Hz" if out["stream_hz"] else "one snapshot a period"
    poll = "" if out["planner_poll_s"] is None else f"; planner poll {out['planner_poll_s'] * 1e3:.2f} ms"
    print(f"planner state-to-command latency over zenoh, {out['timing']}, {stream}, scenario {out['scenario']}, "
          f"backend {out['backend']}, {out['periods']} periods (ready after {out['ready_s']:.1f} s{poll})")
    print(f"  {'ms':36s} {'median':>8s} {'p99':>8s} {'max':>8s}")
    rows = [("state -> command latency", "latency_ms"), ("solve time (solver_stats)", "solve_ms"),
            ("latency - solve (overhead)", "overhead_ms"), ("  of which cmd put -> here", "wire_out_ms")]
    if out["floor_samples"]:
        rows.append((f"floor: echo node round trip (n={out['floor_samples']})", "floor_ms"))
    for name, key in rows:
        f = out[key]
        print(f"  {name:36s} {f['median']:8.3f} {f['p99']:8.3f} {f['max']:8.3f}")
    if out["floor_samples"]:
        print(f"  overhead - floor (medians): {out['overhead_minus_floor_median_ms']:.3f} ms (what the planner adds "
              f"to the two hops)")
    r = out["planner_reports_us"]
    if r:
        print(f"  the planner's own figures (us, p50 / p99): state publication -> taken by its loop "
              f"{r.get('state_wire_in_us_p50', 0):.0f} / {r.get('state_wire_in_us_p99', 0):.0f}; "
              f"taken -> command put, minus the solve {r.get('state_to_command_minus_solve_us_p50', 0):.0f} / "
              f"{r.get('state_to_command_minus_solve_us_p99', 0):.0f}")
    print(f"  fallbacks: {out['fallbacks']};  target: overhead within 0.5 ms of the solve -> "
          f"median {'met' if out['overhead_ms']['median'] <= 0.5 else 'NOT met'}, "
          f"p99 {'met' if out['overhead_ms']['p99'] <= 0.5 else 'NOT met'}")
    return 0


def _run_stack(args: argparse.Namespace) -> int:
    out = bench_stack(args.out)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"the real stack in real time (launch_configs/realtime.yaml): {out['commands']} commands, {out['stop']}")
    print(f"  {'ms':58s} {'median':>8s} {'p99':>8s}")
    for label, key in (("joint state stamp -> command at the plant (the whole loop)", "loop_ms"),
                       ("  joint state stamp -> snapshot published (estimator)", "estimator_ms"),
                       ("  solve time (solver_stats)", "solve_ms")):
        print(f"  {label:58s} {out[key]['median']:8.3f} {out[key]['p99']:8.3f}")
    print(f"  snapshot published -> command at the plant, minus the solve (medians subtracted): "
          f"{out['planner_overhead_estimate_ms']:.3f} ms;  log: {out['mcap']}")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    raise SystemExit(run(p.parse_args()))
