"""``mmpc bench`` (plain): the OCP benchmark. Not a test: it measures and prints, it asserts nothing.

1. **closed loop**: the Table 1 scenarios in the in-process loop (``mmpc.nmpc.closed_loop``:
   exact kinematics, no noise, N = 5, the paper's settings) with each backend, scenario by
   scenario alternating the backends so that both see the same machine load. Per backend,
   over all closed-loop solves: solve time median / p99 / max / std (ms, the whole
   ``Nmpc.solve`` call), iterations, failures (solves that needed a fallback), the settling
   time of each scenario; then the ratio of the medians.
2. **horizon scaling**: the states the fast backend's N = 5 loop visited (the first
   ``--scaling-steps`` of each ``--scaling-scenarios``) solved again, in order and warm
   started, by each backend with N = 5, 10, 20, 40 (no time budget), so every backend and
   horizon sees the same states.

    mmpc bench                              # everything, a text table
    mmpc bench --scenarios 1,2 --backends rti --no-scaling --json
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time

from typing import Any

import numpy as np

__all__ = ["add_arguments", "run", "bench_closed_loop", "bench_horizons"]


def _ints(text: str) -> list[int]:
    try:
        return [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


#: Solver set-ups the benchmark knows besides the backends themselves: name -> NmpcConfig changes.
VARIANTS: dict[str, dict[str, Any]] = {"ipopt-nsc": {"backend": "ipopt", "ipopt_hessian": "no_singularity_curvature"},
            # the RTI without the collision rows (issue 13): `--collisions` runs it beside "rti"
            "rti-nocol": {"backend": "rti", "collision_avoidance": False},
            # the RTI with full Gauss-Newton steps, as before issue 14's line search
            "rti-fullstep": {"backend": "rti", "rti_line_search": False},
            # issue 14, long horizons (nodes/nmpc/README.md): the stopping test on the whole step (the
            # default before session 5: the command's step), a Levenberg-Marquardt term in each QP, the
            # 2-cycles' steps halved, a looser IPM tolerance
            "rti-wholestep": {"backend": "rti", "rti_step_stages": None},
            "rti-lm": {"backend": "rti", "rti_regularisation": 1.0},
            "rti-damped": {"backend": "rti", "rti_cycle_damping": True},
            "rti-tol6": {"backend": "rti", "qp_tol": 1e-6}}


def _names(text: str) -> list[str]:
    from mmpc.nmpc.config import BACKENDS

    names = [t.strip() for t in text.split(",") if t.strip()]
    known = (*BACKENDS, *VARIANTS)
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"expected backends from {', '.join(known)}, got {text!r}")
    return names


def add_arguments(parser) -> None:
    """The OCP benchmark's options, on a parser or an argument group (the dispatcher passes a group)."""
    g = parser
    g.add_argument("--scenarios", type=_ints, default=list(range(1, 9)), help="Table 1 scenarios (default 1-8)")
    g.add_argument("--backends", type=_names, default=["rti", "ipopt"],
                   help="backends (default rti,ipopt; also ipopt-nsc: IPOPT without the (15e) rows' curvature, and "
                        "the RTI set-ups of VARIANTS: rti-nocol, rti-fullstep, rti-wholestep, rti-lm, rti-damped, rti-tol6)")
    g.add_argument("--collisions", action="store_true",
                   help="the RTI with and without the collision rows side by side (= --backends rti,rti-nocol)")
    g.add_argument("--start-goals", type=int, default=0, metavar="N",
                   help="instead: N seeded random reachable goals from the Table 1 starts, 25 periods each, with the "
                        "OCP before issue 18 (hard rows, det) and after (soft rows, log det; with and without "
                        "collisions): which never move off their start")
    g.add_argument("--contacts", action="store_true",
                   help="instead: the scenarios with the collision rows (no budgets), every state checked for contacts "
                        "by PyBullet on the exact shapes (1 mm): converged, at rest or short, and the contacts")
    g.add_argument("--variant", default="paper", help="robot variant (default paper)")
    g.add_argument("--t-max", type=float, default=180.0, dest="t_max_s", help="simulated time limit per scenario, s")
    g.add_argument("--hold", type=float, default=5.0, dest="hold_s", help="time inside the thresholds that ends a run, s")
    g.add_argument("--horizons", type=_ints, default=[5, 10, 20, 40], help="horizons for the scaling (default 5,10,20,40)")
    g.add_argument("--scaling-scenarios", type=_ints, default=[1, 7], help="scenarios whose states the scaling replays")
    g.add_argument("--scaling-steps", type=int, default=40, help="states per scaling scenario (default 40)")
    g.add_argument("--no-scaling", action="store_true", help="skip the horizon scaling")
    g.add_argument("--horizon", type=int, default=5, help="N of the closed loop (default 5, the paper's)")
    g.add_argument("--tau", type=float, default=None, dest="tau_s", help="tau_s of the closed loop (default the paper's)")
    g.add_argument("--no-budgets", action="store_true",
                   help="the closed loop without the wall-clock budgets (deterministic: the machine's load cannot "
                        "cut an iteration short)")
    g.add_argument("--profile", action="store_true",
                   help="instead: where the CPU time of one RTI solve goes (linearisation, QP, HPIPM, line search, "
                        "broad phase, next-instant checks, the rest), at each of --horizons, collision rows on and off, "
                        "over the replayed states of --scaling-scenarios; with --backends rti,rti-lm,... those RTI "
                        "set-ups side by side, alternating")
    g.add_argument("--cycles", type=int, default=0, metavar="N",
                   help="instead: at horizon N, over the replayed states of --scaling-scenarios, how the RTI's solves "
                        "end (converged, or at the iteration limit in a 2-cycle: successive steps reversed), where the "
                        "last step is largest and whether the active set changes (per --backends RTI set-up)")
    g.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _stats_ms(times_s) -> dict:
    t = np.asarray(times_s, float) * 1e3
    if t.size == 0:
        return {"n": 0}
    return {"n": int(t.size), "median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)),
            "max_ms": float(np.max(t)), "std_ms": float(np.std(t)), "mean_ms": float(np.mean(t))}


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os

    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def _load() -> str:
    import os

    try:
        return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        return "?"


def _build(robot, backend: str, **changes):
    from mmpc.nmpc import Nmpc, NmpcConfig

    cfg = NmpcConfig(**{"backend": backend, **VARIANTS.get(backend, {}), **changes})
    nmpc = Nmpc(robot, cfg)
    info = nmpc.compile_info
    return nmpc, {"build_s": nmpc.build_time_s, "compiled": info.library is not None, "cached": info.cached,
                  "compile_s": info.compile_time_s}


def bench_closed_loop(robot, scenarios: list[int], backends: list[str], t_max_s: float, hold_s: float,
                      variant: str, progress=None, **changes) -> tuple[dict, dict]:
    """Closed-loop solve statistics per backend; also returns the fast loop's states per scenario."""
    from mmpc.model.scenarios import load_scenarios
    from mmpc.nmpc.closed_loop import run_scenario

    table = load_scenarios(variant=variant)
    nmpcs, builds = {}, {}
    for b in backends:
        nmpcs[b], builds[b] = _build(robot, b, **changes)
    per: dict[str, dict[str, Any]] = {
        b: {"times": [], "cpu": [], "iterations": [], "failures": 0, "fallbacks": {"none": 0, "shifted": 0, "zero": 0},
            "scenarios": {}} for b in backends}
    states = {}
    for s in scenarios:
        for b in backends:
            r = run_scenario(table[s], nmpcs[b], t_max_s=t_max_s, hold_s=hold_s, keep_states=(b == backends[0]))
            if b == backends[0]:
                states[s] = ((table[s].p_ref, table[s].R_ref), r.states)
            d = per[b]
            d["times"].extend(r.solve_time_s.tolist())
            d["cpu"].extend(r.solve_cpu_time_s.tolist())
            d["iterations"].extend(r.iterations.tolist())
            d["failures"] += r.failures
            for k, v in r.summary()["fallbacks"].items():
                d["fallbacks"][k] += v
            d["scenarios"][s] = {"converged": r.converged, "settled_at_s": r.settled_at_s,
                                 "final_position_error_m": float(r.position_error_m[-1]),
                                 "final_orientation_error": float(r.orientation_error[-1]),
                                 "max_box_violation_m": r.max_box_violation_m,
                                 "max_joint_violation_rad": r.max_joint_violation_rad,
                                 "min_manipulability": float(np.min(r.manipulability[1:])),
                                 "solves": int(r.solve_time_s.size), "wall_s": r.wall_time_s}
            if progress:
                progress(f"scenario {s} {b}: settled {r.settled_at_s} s, median {np.median(r.solve_time_s) * 1e3:.2f} ms")
    out = {}
    for b in backends:
        d = per[b]
        it = np.asarray(d["iterations"], float)
        out[b] = {**_stats_ms(d["times"]), "cpu": _stats_ms(d["cpu"]), "iterations_mean": float(it.mean()) if it.size else None,
                  "iterations_max": int(it.max()) if it.size else None, "failures": d["failures"],
                  "fallbacks": d["fallbacks"], "scenarios": d["scenarios"], **builds[b]}
    return out, states


def bench_horizons(robot, states: dict, horizons: list[int], backends: list[str], progress=None) -> dict:
    """Per backend and N: solve-time statistics over the same replayed states (warm started, no budget)."""
    out: dict = {b: {} for b in backends}
    for N in horizons:
        for b in backends:
            nmpc, build = _build(robot, b, horizon=N, time_budget_s=None, rti_iteration_budget_s=None)
            times, cpu, iters, fails = [], [], [], 0
            for ref, seq in states.values():
                nmpc.reset()
                for m in seq:
                    r = nmpc.solve(m, ref)
                    times.append(r.solve_time_s)
                    cpu.append(r.solve_cpu_time_s)
                    iters.append(r.iterations)
                    fails += int(r.status != 0)
            out[b][N] = {**_stats_ms(times), "cpu": _stats_ms(cpu), "iterations_mean": float(np.mean(iters)) if iters else None,
                         "failures": fails, **build}
            if progress:
                progress(f"horizon N={N} {b}: median {np.median(times) * 1e3:.2f} ms")
    return out


def _table(report: dict) -> str:
    lines = []
    cl = report["closed_loop"]
    backends = list(cl)
    lines.append(f"OCP benchmark: {report['machine']}; scenarios {report['scenarios']}, N = {report.get('horizon', 5)}, "
                 f"tau = {report.get('tau_s') or 0.15} s")
    lines.append(f"load average at start / end: {report['load_start']} / {report.get('load_end')} "
                 "(wall times include other processes' load; CPU times do not)")
    lines.append("")
    lines.append("closed loop, all solves (ms)  " + "".join(f"{b:>14}" for b in backends))
    for key, label in (("n", "solves"), ("median_ms", "median"), ("p99_ms", "p99"), ("max_ms", "max"),
                       ("std_ms", "std"), ("iterations_mean", "iterations (mean)"), ("iterations_max", "iterations (max)"),
                       ("failures", "failures"), ("build_s", "build s"), ("compile_s", "compile s")):
        vals = []
        for b in backends:
            v = cl[b].get(key)
            vals.append(f"{v:>14.3f}" if isinstance(v, float) else f"{v!s:>14}")
        lines.append(f"  {label:<28}" + "".join(vals))
    for key, label in (("median_ms", "CPU median"), ("p99_ms", "CPU p99"), ("max_ms", "CPU max")):
        lines.append(f"  {label:<28}" + "".join(f"{cl[b]['cpu'].get(key, float('nan')):>14.3f}" for b in backends))
    if "ratio" in report:
        r = report["ratio"]
        lines.append(f"  {'median fast/ipopt':<28}{r['fast_over_ipopt_median']:>14.4f}   (ipopt/fast = {r['speedup_median']:.1f}x)")
    if "collision_ratio" in report:
        r = report["collision_ratio"]
        lines.append(f"  {'median rti/rti-nocol':<28}{r['median']:>14.3f}   (max {r['max']:.3f})")
    lines.append("")
    lines.append("settling time (s) per scenario " + "".join(f"{b:>14}" for b in backends))
    for s in report["scenarios"]:
        vals = []
        for b in backends:
            sc = cl[b]["scenarios"].get(s)
            settled = sc["settled_at_s"] if sc else None
            vals.append(f"{settled:>14.2f}" if settled is not None else
                        f"{'short ' + format(sc['final_position_error_m'], '.3f') + ' m':>14}" if sc else f"{'-':>14}")
        lines.append(f"  scenario {s:<20}" + "".join(vals))
    if "horizons" in report:
        hz = report["horizons"]
        lines.append("")
        lines.append("horizon scaling, same states (ms: median / max; iterations)")
        for b, per_n in hz.items():
            for N, d in per_n.items():
                lines.append(f"  {b:<6} N = {N:<4} {d.get('median_ms', float('nan')):>9.3f} / {d.get('max_ms', float('nan')):>9.3f}"
                             f"   (CPU {d['cpu'].get('median_ms', float('nan')):.3f} / {d['cpu'].get('max_ms', float('nan')):.3f})"
                             f"   it {d.get('iterations_mean', float('nan')):.2f}   failures {d.get('failures')}"
                             f"   build {d.get('build_s', 0):.1f} s")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from mmpc.model.robot import RobotModel

    from mmpc.errors import ConfigError
    from mmpc.model.scenarios import load_scenarios

    if getattr(args, "collisions", False):
        args.backends = ["rti", "rti-nocol"]
    robot = RobotModel.load(args.variant)
    known = sorted(load_scenarios(variant=args.variant))
    unknown = sorted((set(args.scenarios) | set(args.scaling_scenarios)) - set(known))
    if unknown:
        raise ConfigError(f"--scenarios / --scaling-scenarios: unknown scenario(s) {unknown} (expected some of {known})")
    if getattr(args, "start_goals", 0):
        return _start_goals(robot, args)
    if getattr(args, "contacts", False):
        return _contacts(robot, args)
    if getattr(args, "profile", False):
        return _profile(robot, args)
    if getattr(args, "cycles", 0):
        return _cycles(robot, args)
    load0 = _load()
    say = (lambda m: print(m, file=sys.stderr, flush=True)) if args.json else (lambda m: print("  ..", m, flush=True))
    t0 = time.perf_counter()
    changes = {"horizon": args.horizon, **({"tau_s": args.tau_s} if args.tau_s else {}),
               **({"time_budget_s": None, "rti_iteration_budget_s": None} if args.no_budgets else {})}
    cl, states = bench_closed_loop(robot, args.scenarios, args.backends, args.t_max_s, args.hold_s, args.variant, say,
                                   **changes)
    report = {"machine": _machine(), "load_start": load0,
              "command": "mmpc bench " + " ".join(sys.argv[2:]), "scenarios": args.scenarios, "closed_loop": cl,
              "horizon": args.horizon, "tau_s": args.tau_s}
    if "rti" in cl and "ipopt" in cl:
        ratio = cl["rti"]["median_ms"] / cl["ipopt"]["median_ms"]
        report["ratio"] = {"fast_over_ipopt_median": ratio, "speedup_median": 1.0 / ratio}
    if "rti" in cl and "rti-nocol" in cl:
        report["collision_ratio"] = {"median": cl["rti"]["median_ms"] / cl["rti-nocol"]["median_ms"],
                                     "max": cl["rti"]["max_ms"] / cl["rti-nocol"]["max_ms"]}
    if not args.no_scaling:
        sel = {s: (states[s][0], states[s][1][: args.scaling_steps]) for s in args.scaling_scenarios if s in states}
        report["horizons"] = bench_horizons(robot, sel, args.horizons, args.backends, say)
    report["wall_s"] = time.perf_counter() - t0
    report["load_end"] = _load()
    if args.json:
        print(json.dumps(report, indent=2, default=lambda o: o.item() if hasattr(o, "item") else str(o)))
    else:
        print(_table(report))
    return 0


#: The OCP before issue 18 (hard rows, det(J J^T), the check at the OCP's threshold) and after.
FREEZE_CONFIGS: dict[str, dict[str, Any]] = {
    "before": {"soft_constraints": False, "singularity_form": "det", "collision_avoidance": False,
               "singularity_check_factor": 2.0, "rti_keep_iterate": False},
    "after": {"collision_avoidance": False},
    "after+collisions": {},
}


def _start_goals(robot, args) -> int:
    """``--start-goals N``: which seeded random reachable goals freeze at their start, per OCP."""
    from mmpc.model.scenarios import load_scenarios
    from mmpc.nmpc import Nmpc, NmpcConfig
    from mmpc.nmpc.goals import random_goals, start_freezes

    table = load_scenarios(variant=args.variant)
    nmpcs = {name: Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None, **changes))
             for name, changes in FREEZE_CONFIGS.items()}
    goals = random_goals(robot, table, args.start_goals, seed=1, collision=nmpcs["after+collisions"].ocp.collision)
    frozen: dict[str, list] = {name: [] for name in nmpcs}
    for g in goals:
        for name, nmpc in nmpcs.items():
            f, why = start_freezes(nmpc, g)
            if f:
                frozen[name].append(g.index)
                print(f"goal {g.index} (start of scenario {g.scenario.id}, p_ref {np.round(g.p_ref, 3).tolist()}): "
                      f"frozen with '{name}': {why}", flush=True)
    print(f"{len(goals)} goals (seed 1, variant {args.variant}); frozen at their start: "
          + "; ".join(f"{name}: {len(v)} {v}" for name, v in frozen.items()))
    return 0


def _contacts(robot, args) -> int:
    """``--contacts``: each scenario with the collision rows, its states checked by PyBullet."""
    from mmpc.model.scenarios import load_scenarios
    from mmpc.nmpc import Nmpc, NmpcConfig
    from mmpc.nmpc.closed_loop import run_scenario
    from mmpc.plant.contacts import ContactChecker

    table = load_scenarios(variant=args.variant)
    nmpc = Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None))
    checker = ContactChecker.standalone(args.variant)
    try:
        for s in args.scenarios:
            r = run_scenario(table[s], nmpc, t_max_s=args.t_max_s, hold_s=args.hold_s, keep_states=True)
            states_in_contact, deepest = 0, 0.0
            for m in r.states:
                checker.set_configuration(m.q, m.base_pose)
                found = checker.contacts(1e-3)
                if found:
                    states_in_contact += 1
                    deepest = max(deepest, found[0].depth_m)
            last = np.array([m.q for m in r.states[-20:]])
            rest = float(np.max(np.abs(np.diff(last, axis=0)))) < 1e-3
            outcome = f"converged at {r.settled_at_s:.2f} s" if r.converged else \
                f"{'at rest' if rest else 'moving'}, {r.position_error_m[-1]:.4f} m short"
            print(f"{args.variant} scenario {s}: {outcome}; states with a contact > 1 mm: {states_in_contact} "
                  f"(deepest {deepest * 1e3:.1f} mm); failures {r.failures}; min det(JJ^T) "
                  f"{float(np.min(r.manipulability[1:])):.2e}", flush=True)
    finally:
        checker.close()
    return 0


def bench_profile(robot, states: dict, horizons: list[int], collisions: tuple[bool, ...] = (True, False),
                  variants: tuple[str, ...] = ("rti",)) -> dict:
    """Per (N, collision rows, variant): medians over the replayed states of the CPU time of each part
    of a solve (``Nmpc.profile``), the whole solve's CPU time and the rest (Python around the parts).
    The variants (VARIANTS' RTI set-ups) alternate at each (N, collision rows): the same load."""
    from mmpc.nmpc import Nmpc, NmpcConfig

    out: dict = {}
    for N in horizons:
        for col, name in ((c, v) for c in collisions for v in variants):
            changes = {k: v for k, v in VARIANTS.get(name, {}).items() if k not in ("backend", "collision_avoidance")}
            nmpc = Nmpc(robot, NmpcConfig(horizon=N, collision_avoidance=col, time_budget_s=None,
                                          rti_iteration_budget_s=None, **changes))
            rows: list[dict] = []
            for ref, seq in states.values():
                nmpc.reset()
                for m in seq:
                    r = nmpc.solve(m, ref)
                    prof = {k: v for k, v in nmpc.profile.items()}
                    prof["total_s"] = r.solve_cpu_time_s
                    prof["sqp_iterations"] = r.iterations
                    prof["failed"] = float(r.status != 0)
                    rows.append(prof)
            keys = sorted({k for row in rows for k in row})
            med = {k: float(np.median([row.get(k, 0.0) for row in rows])) for k in keys}
            timed = [k for k in keys if k.endswith("_s") and k not in ("total_s", "hpipm_s")]
            rest = [row["total_s"] - sum(row.get(k, 0.0) for k in timed) for row in rows]
            med["rest_s"] = float(np.median(rest))
            med["max_total_s"] = float(np.max([row["total_s"] for row in rows]))
            med["mean_sqp_iterations"] = float(np.mean([row["sqp_iterations"] for row in rows]))
            med["failures"] = int(sum(row["failed"] for row in rows))
            out[f"N={N} collisions={'on' if col else 'off'}" + (f" {name}" if len(variants) > 1 else "")] = med
    return out


def _replayed_states(robot, args) -> dict:
    """The first --scaling-steps states of each --scaling-scenarios, visited by the N = 5 loop without budgets."""
    from mmpc.model.scenarios import load_scenarios
    from mmpc.nmpc import Nmpc, NmpcConfig
    from mmpc.nmpc.closed_loop import run_scenario

    table = load_scenarios(variant=args.variant)
    loop = Nmpc(robot, NmpcConfig(time_budget_s=None, rti_iteration_budget_s=None))
    states = {}
    for s in args.scaling_scenarios:
        r = run_scenario(table[s], loop, t_max_s=args.scaling_steps * loop.config.tau_s, hold_s=0.0, keep_states=True)
        states[s] = ((table[s].p_ref, table[s].R_ref), r.states[: args.scaling_steps])
    return states


def _rti_variants(args) -> tuple[str, ...]:
    """The RTI set-ups among --backends (the collision rows are on and off in every one), "rti" if none."""
    variants = tuple(b for b in args.backends if b == "rti" or VARIANTS.get(b, {}).get("backend") == "rti")
    return tuple(dict.fromkeys(b for b in variants if b != "rti-nocol")) or ("rti",)


def bench_cycles(robot, states: dict, N: int, variants: tuple[str, ...]) -> dict:
    """Per RTI set-up at horizon N: how the solves of the replayed states end. A solve at the iteration
    limit whose last two steps point against each other (cosine < -0.5) is a 2-cycle; the largest entry
    of its last step is put in the head or the tail half of the horizon (the end state: "x_N"), and an
    active set change is a row whose multiplier crosses 1e-3 in the last three iterations."""
    from mmpc.nmpc import Nmpc, NmpcConfig

    out: dict = {}
    for name in variants:
        changes = {k: v for k, v in VARIANTS.get(name, {}).items() if k != "backend"}
        nmpc = Nmpc(robot, NmpcConfig(horizon=N, time_budget_s=None, rti_iteration_budget_s=None, **changes))
        ocp, limit = nmpc.ocp, nmpc.config.rti_iterations
        labels = ["p"] * 3 + ["theta"] * 9 + ["q"] * 7 + ["yaw"] + ["u"] * 3 + ["qdot"] * 7 + ["slack"] * ocp.NS
        ends: dict[str, int] = {}
        where: dict[str, int] = {}
        changed = 0
        iterations = []
        for ref, seq in states.values():
            nmpc.reset()
            for m in seq:
                nmpc.backend.trace = []
                r = nmpc.solve(m, ref)
                trace, nmpc.backend.trace = nmpc.backend.trace, None
                iterations.append(r.iterations)
                if r.iterations < limit or len(trace) < 2:
                    kind = "converged" if r.converged else "stopped"
                    ends[kind] = ends.get(kind, 0) + 1
                    continue
                (a, _), (b, _) = trace[-1], trace[-2]
                cos = float(a @ b) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-300)
                kind = "2-cycle" if cos < -0.5 else "limit, no cycle"
                ends[kind] = ends.get(kind, 0) + 1
                stage, offset = divmod(int(np.argmax(np.abs(a))), ocp.block)
                part = "x_N " + labels[offset] if stage >= ocp.N else \
                    f"{'head' if stage < ocp.N // 2 else 'tail'} {labels[offset]}"
                where[f"{kind}: {part}"] = where.get(f"{kind}: {part}", 0) + 1
                active = [frozenset(np.flatnonzero(np.abs(lam) > 1e-3).tolist()) for _, lam in trace[-3:]]
                changed += int(len(set(active)) > 1)
        out[name] = {"solves": len(iterations), "mean_sqp_iterations": float(np.mean(iterations)), "ends": ends,
                     "largest_last_step": dict(sorted(where.items(), key=lambda kv: -kv[1])),
                     "active_set_changes_at_limit": changed}
    return out


def _cycles(robot, args) -> int:
    """``--cycles N``: bench_cycles over the replayed states, one line per RTI set-up."""
    states = _replayed_states(robot, args)
    load0 = _load()
    report = {"machine": _machine(), "load_start": load0, "horizon": args.cycles,
              "cycles": bench_cycles(robot, states, args.cycles, _rti_variants(args)), "load_end": _load()}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"RTI solves at N = {args.cycles} over {sum(len(v[1]) for v in states.values())} replayed states of scenarios "
          f"{args.scaling_scenarios} (no budgets); load {load0} -> {report['load_end']}")
    for name, d in report["cycles"].items():
        print(f"  {name}: {d['mean_sqp_iterations']:.2f} SQP iterations a solve; ends {d['ends']}; active set changing "
              f"in the last three iterations of {d['active_set_changes_at_limit']} of those at the limit")
        print("    largest entry of the last step: " + ", ".join(f"{k} {v}" for k, v in d["largest_last_step"].items()))
    return 0


def _profile(robot, args) -> int:
    """``--profile``: the breakdown table of bench_profile, on the first --scaling-steps states of
    each --scaling-scenarios (visited by the N = 5 loop without budgets)."""
    states = _replayed_states(robot, args)
    load0 = _load()
    variants = _rti_variants(args)
    report: dict[str, Any] = {"machine": _machine(), "load_start": load0,
                              "parts": bench_profile(robot, states, args.horizons, variants=variants), "load_end": _load()}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    parts = ("linearisation_s", "qp_s", "hpipm_s", "line_search_s", "broad_phase_s", "safe_step_s", "rest_s", "total_s",
             "max_total_s")
    print(f"RTI solve, CPU ms (medians per solve over {sum(len(v[1]) for v in states.values())} states of scenarios "
          f"{args.scaling_scenarios}, no budgets); load {load0} -> {report['load_end']}")
    print(f"  {'':<36}" + "".join(f"{p[:-2]:>14}" for p in parts) + f"{'SQP it':>9}{'QP it':>8}{'fail':>6}")
    for name, med in report["parts"].items():
        print(f"  {name:<36}" + "".join(f"{med.get(p, 0.0) * 1e3:>14.3f}" for p in parts)
              + f"{med['mean_sqp_iterations']:>9.2f}{med.get('qp_iterations', 0.0):>8.1f}{med['failures']:>6}")
    return 0
