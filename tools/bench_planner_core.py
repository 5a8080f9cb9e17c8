"""``mmpc bench --planner --core``: the planner's Python before the command's put, in process.

What one control period costs the planner process on the command's path, without the solve
and without the wire: ``robot_state`` message -> snapshot -> ``PlannerCore.command`` (schedule,
feedback, latency compensation, the controller's answer) -> ``release_problem`` ->
``cmd`` message built (the put itself, encoding included, is not timed). The controller is a
replay of real NMPC answers recorded first from a closed loop of a Table 1 scenario (the
kinematic plant of ``mmpc.nmpc.closed_loop``), so the solve costs nothing and what is timed is
the planner's own Python. Realtime settings (latency compensation on, ``now`` = stamp + 5 ms).

``--compare REV``: the same measurement of the tree at git revision REV (exported with ``git
archive``), in alternating rounds in the same run, so that both see the same machine load.
Each tree runs in its own process from a link tree (``mmpc`` -> its ``nodes/``, ``msgs/``,
``tools/``); this file is the worker in both (it uses only the planner's public API).
Speed is measured and printed, never asserted in tests.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["add_arguments", "run", "measure"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--periods", type=int, default=300, help="control periods a round (default 300)")
    parser.add_argument("--rounds", type=int, default=5, help="rounds a tree, alternating (default 5)")
    parser.add_argument("--scenario", type=int, default=1, help="Table 1 scenario of the recorded loop (default 1)")
    parser.add_argument("--compare", metavar="REV", default=None, help="also measure the tree at git revision REV")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def measure(periods: int, scenario: int) -> dict:
    """Per-period times (us) of the command's path, the solve replayed (in this process's mmpc)."""
    from mmpc.model.scenarios import load_scenarios
    from mmpc.nmpc.closed_loop import KinematicPlant
    from mmpc.planner import messages
    from mmpc.planner.core import PlannerCore
    from mmpc.planner.params import PlannerParams
    from mmpc.model.pose import vec9
    from mmpc.msgs import codec

    params = PlannerParams(scenario=scenario)
    core0 = PlannerCore(params, wall_clock_budgets=False)
    nmpc = core0.controller
    sc = load_scenarios(variant=params.variant)[scenario]
    plant = KinematicPlant(core0.robot, sc.initial_base_pose, sc.initial_q)
    tau_ns = core0.tau_ns
    msgs, results = [], []
    for k in range(periods):  # record: the states and the NMPC's answers of a real closed loop
        m = plant.measure()
        stamp = (k + 1) * tau_ns
        msgs.append(codec.new("mmpc_msgs/msg/RobotState", header=codec.header(stamp, "odom"),
                              base_pose=m.base_pose, q=m.q, qdot=np.zeros(7), base_covariance=np.zeros(9),
                              p_world_ee=m.p_world_ee, theta_world_ee=vec9(m.R_world_ee)))
        r = nmpc.solve(m, (sc.p_ref, sc.R_ref))
        results.append(r)
        plant.step(r.u, r.qdot, params.tau_s)

    class Replay:
        def __init__(self) -> None:
            self.k = 0

        def solve(self, measured, reference):
            r = results[self.k % len(results)]
            self.k += 1
            return r

    core = PlannerCore(params, controller=Replay(), latency_compensation=True)
    times_us = []
    for msg in msgs:
        stamp = codec.time_to_ns(msg.header.stamp)
        now = stamp + 5_000_000
        t0 = time.perf_counter_ns()
        snap = messages.snapshot_from_msg(msg)
        out = core.command(snap, now)
        if not hasattr(out, "kind") and core.release_problem(out, now) is None:
            messages.command_msg(out, now)
        t1 = time.perf_counter_ns()
        times_us.append((t1 - t0) * 1e-3)
        if not hasattr(out, "kind"):
            core.assess(out)  # off the command's path, as the node does after the put
    a = np.asarray(times_us[10:])
    return {"periods": int(a.size), "median_us": float(np.median(a)), "p90_us": float(np.percentile(a, 90)),
            "p99_us": float(np.percentile(a, 99))}


def _link_tree(src: Path, dest: Path) -> Path:
    """``dest/mmpc``: links to ``src/nodes/*``, with ``msgs`` and ``tools`` linked in (no install)."""
    pkg = dest / "mmpc"
    pkg.mkdir(parents=True)
    for entry in (src / "nodes").iterdir():
        (pkg / entry.name).symlink_to(entry.resolve())
    (pkg / "msgs").symlink_to((src / "msgs").resolve())
    (pkg / "tools").symlink_to((src / "tools").resolve())
    return dest


def _worker(tree: Path, periods: int, scenario: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", str(periods), str(scenario)],
                         env=env, capture_output=True, text=True, check=True, cwd=tree)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(args: argparse.Namespace) -> int:
    repo = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"this tree": _link_tree(repo, Path(tmp) / "this")}
        if args.compare:
            src = Path(tmp) / "src"
            src.mkdir()
            archive = subprocess.run(["git", "-C", str(repo), "archive", args.compare], capture_output=True, check=True)
            subprocess.run(["tar", "-x", "-C", str(src)], input=archive.stdout, check=True)
            trees[args.compare] = _link_tree(src, Path(tmp) / "rev")
        rounds: dict[str, list[dict]] = {name: [] for name in trees}
        for _ in range(args.rounds):
            for name, tree in trees.items():
                rounds[name].append(_worker(tree, args.periods, args.scenario))
    out = {name: {k: float(np.median([r[k] for r in rs])) for k in ("median_us", "p90_us", "p99_us")}
           for name, rs in rounds.items()}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"planner, Python before the command's put (solve replayed), scenario {args.scenario}, "
          f"{args.periods} periods x {args.rounds} rounds a tree, alternating; medians over rounds, us")
    print(f"  {'tree':20s} {'median':>8s} {'p90':>8s} {'p99':>8s}")
    for name, f in out.items():
        print(f"  {name:20s} {f['median_us']:8.1f} {f['p90_us']:8.1f} {f['p99_us']:8.1f}")
    return 0


if __name__ == "__main__" and len(sys.argv) == 4 and sys.argv[1] == "--worker":
    print(json.dumps(measure(int(sys.argv[2]), int(sys.argv[3]))))
