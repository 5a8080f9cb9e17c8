"""``mmpc bench``: one entry point for every benchmark of the project.

    mmpc bench [OCP options]            the default suite: NMPC solve times (issue 3)
    mmpc bench --transport [options]    zenoh round trips between processes, codec costs
    mmpc bench --plant | --estimator | --planner | --logger [options]
    mmpc bench --goals FILE.yaml [--limit N]   a goal set through the whole stack (issue 18)
    mmpc bench --track [--modes lockstep]      trajectory tracking, preview against no preview (issue 17)

A suite is a module with ``add_arguments(parser)`` and ``run(args) -> int``. Everything after
a suite flag belongs to that suite (``mmpc bench --transport --help`` shows its options).
The default suite's options are read straight from ``mmpc bench``'s command line, so its
module must be cheap to import (heavy imports inside ``run``). Add a suite with one line in
``SUITES``. Benchmarks print figures; no test asserts on them.
"""
from __future__ import annotations

import argparse
import importlib

from mmpc.errors import ConfigError

#: flag -> (module, one-line help)
SUITES: dict[str, tuple[str, str]] = {
    "transport": ("mmpc.tools.bench_transport", "zenoh round-trip latency between two processes, codec encode/decode"),
    "plant": ("mmpc.tools.bench_plant", "plant: lockstep physics throughput, per-period overhead"),
    "estimator": ("mmpc.tools.bench_estimator", "estimator: joint state to state snapshot latency"),
    "planner": ("mmpc.tools.bench_planner", "planner: state-to-command latency over zenoh"),
    "logger": ("mmpc.tools.bench_logger", "logger: lossless throughput, replay throughput"),
    "goals": ("mmpc.tools.bench_goals", "a goal set (FILE.yaml) through the whole stack: rate converged, failures"),
    "collision-cost": ("mmpc.tools.bench_collision_cost",
                       "the collision rows' cost split from their terminal weight's (issue 13), one loop"),
    "track": ("mmpc.tools.bench_track", "trajectory tracking through the stack: preview against the moving point"),
}
#: the suite `mmpc bench` runs without a suite flag
DEFAULT_SUITE: tuple[str, str] = ("mmpc.nmpc.bench", "NMPC solve times of the eight scenarios, per backend")


def _import(module: str):
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            return None
        raise


def add_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("suites (everything after the flag goes to that suite)")
    for flag, (_, help_text) in SUITES.items():
        group.add_argument(f"--{flag}", nargs=argparse.REMAINDER, metavar="OPTIONS", help=help_text)
    default = _import(DEFAULT_SUITE[0])
    if default is not None:
        default.add_arguments(parser.add_argument_group(f"default suite: {DEFAULT_SUITE[1]}"))


def run(args: argparse.Namespace) -> int:
    for flag, (module, help_text) in SUITES.items():
        rest = getattr(args, flag.replace("-", "_"), None)
        if rest is None:
            continue
        mod = _import(module)
        if mod is None:
            raise ConfigError(f"mmpc bench --{flag}: its module {module} does not exist yet")
        sub = argparse.ArgumentParser(prog=f"mmpc bench --{flag}", description=help_text)
        mod.add_arguments(sub)
        return int(mod.run(sub.parse_args(rest)) or 0)
    default = _import(DEFAULT_SUITE[0])
    if default is None:
        raise ConfigError(f"the default benchmark ({DEFAULT_SUITE[0]}) does not exist yet; "
                          f"choose a suite: {', '.join('--' + s for s in SUITES)}")
    return int(default.run(args) or 0)
