"""What the collision rows cost the RTI, and what their terminal weight does (issue 13's benchmark, split).

    mmpc bench --collision-cost                      # Table 1, paper variant, one run
    mmpc bench --collision-cost --json > cost.json

`mmpc bench --collisions` compares the RTI with the collision rows against the RTI without them;
but with the rows the terminal position weight is ``S_p_collision`` (50), without them the paper's
S_p (2), so that ratio mixes the rows and the weight. Here a third set-up, the RTI without rows and
with S_p = 50, runs in the same loop (the three alternating scenario by scenario, with the real-time
budgets, as `mmpc bench`), and the medians are given over every closed-loop solve and over the
reachable scenarios 3 to 6 only (with the rows the unreachable 1, 2, 7 and 8 run to the time limit
at rest on their constraints, so they hold most of the solves). A benchmark, never a test.
"""
from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING

import numpy as np

from mmpc.tools.bench_ocp import VARIANTS, _build, _load, _stats_ms

if TYPE_CHECKING:
    from mmpc.nmpc.closed_loop import ClosedLoopResult

__all__ = ["SETUPS", "add_arguments", "run", "run_setups"]

#: name -> NmpcConfig changes (the first two are `mmpc bench --collisions`' "rti" and "rti-nocol")
SETUPS = {"rti": {}, "rti-nocol": VARIANTS["rti-nocol"], "rti-nocol-sp50": {**VARIANTS["rti-nocol"], "S_p": 50.0}}
SUBSETS = {"all": (1, 2, 3, 4, 5, 6, 7, 8), "reachable 3-6": (3, 4, 5, 6)}


def run_setups(robot, t_max_s: float = 180.0, hold_s: float = 5.0, progress=None) -> dict:
    """Per set-up and subset: wall and CPU statistics (ms) and the mean SQP iterations a solve."""
    from mmpc.model.scenarios import load_scenarios
    from mmpc.nmpc.closed_loop import run_scenario

    table = load_scenarios(variant=robot.variant)
    nmpcs = {name: _build(robot, "rti", **{k: v for k, v in changes.items() if k != "backend"})[0]
             for name, changes in SETUPS.items()}
    runs: dict[str, dict[int, ClosedLoopResult]] = {name: {} for name in SETUPS}
    for s in SUBSETS["all"]:
        for name, nmpc in nmpcs.items():
            r = runs[name][s] = run_scenario(table[s], nmpc, t_max_s=t_max_s, hold_s=hold_s)
            if progress:
                progress(f"scenario {s} {name}: settled {r.settled_at_s} s, {r.solve_time_s.size} solves, "
                         f"CPU median {np.median(r.solve_cpu_time_s) * 1e3:.2f} ms")
    out: dict[str, dict] = {}
    for subset, ids in SUBSETS.items():
        for name in SETUPS:
            rs = [runs[name][s] for s in ids]
            out[f"{subset}: {name}"] = {"wall": _stats_ms(np.concatenate([r.solve_time_s for r in rs]).tolist()),
                                        "cpu": _stats_ms(np.concatenate([r.solve_cpu_time_s for r in rs]).tolist()),
                                        "sqp_iterations_mean": float(np.mean(np.concatenate([r.iterations for r in rs]))),
                                        "settled_s": {s: runs[name][s].settled_at_s for s in ids}}
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """`mmpc bench --collision-cost` options."""
    p.add_argument("--variant", default="paper")
    p.add_argument("--json", action="store_true", help="the figures as JSON on stdout")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mmpc bench --collision-cost", description=__doc__.split("\n")[0])
    add_arguments(p)
    return run(p.parse_args(argv))


def run(args: argparse.Namespace) -> int:
    """The three set-ups in one loop; the table (or JSON) on stdout."""
    from mmpc.model.robot import RobotModel

    load0 = _load()
    res = run_setups(RobotModel.load(args.variant), progress=lambda m: print(m, file=sys.stderr, flush=True))
    report = {"load_start": load0, "load_end": _load(), "results": res}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"RTI solve times (ms; median / max, CPU median / max; SQP iterations a solve); load {load0} -> {report['load_end']}")
    for key, d in res.items():
        print(f"  {key:<30} wall {d['wall']['median_ms']:7.2f} / {d['wall']['max_ms']:7.1f}   CPU {d['cpu']['median_ms']:6.2f} / "
              f"{d['cpu']['max_ms']:6.1f}   it {d['sqp_iterations_mean']:.2f}")
    for subset in SUBSETS:
        c = {name: res[f"{subset}: {name}"]["cpu"]["median_ms"] for name in SETUPS}
        print(f"  {subset}: CPU median ratio rows / no rows {c['rti'] / c['rti-nocol']:.2f}x, rows / no rows at S_p 50 "
              f"{c['rti'] / c['rti-nocol-sp50']:.2f}x, S_p 50 / S_p 2 without rows {c['rti-nocol-sp50'] / c['rti-nocol']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
