"""Replay a run's log through the planner's progress supervision: would it have said ``stuck``, and how close was it?

    python -m mmpc.tools.progress_replay runs/scenarios/scenario_7.mcap [more.mcap ...]
    python -m mmpc.tools.progress_replay LOG.mcap --launch-file my_run.yaml --set stuck_after_s=10

For each log: the planner's ``solver_stats`` (errors, solve outcome) and the estimator's
``robot_state`` (the measured end-effector pose at the same stamp) are fed to
:class:`mmpc.planner.progress.ProgressSupervisor` with the progress and convergence parameters
of a launch file's planner (default: ``launch_configs/default.yaml``, i.e. common.yaml's), and
it prints the events that stream causes and the longest stretch without progress (the margin
to ``stuck_after_s``). This is how the README's "no false stuck on slow runs" figures are made.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from mmpc import config
from mmpc.paths import LAUNCH_DIR
from mmpc.planner.params import ConvergenceParams
from mmpc.planner.progress import HELD_STATUS, ProgressParams, ProgressSample, ProgressSupervisor
from mmpc.runtime.launch_file import load_launch_file

__all__ = ["replay", "planner_settings"]


def planner_settings(launch_file: Path) -> tuple[ProgressParams, ConvergenceParams]:
    """The first planner's ``progress`` and ``convergence`` parameters in a launch file."""
    plan = load_launch_file(launch_file)
    node = next(n for n in plan.nodes if n.kind == "planner")
    return (config.from_dict(ProgressParams, node.params["progress"], source=str(launch_file)),
            config.from_dict(ConvergenceParams, node.params["convergence"], source=str(launch_file)))


def replay(path: Path, progress: ProgressParams, convergence: ConvergenceParams) -> dict:
    """Events and the longest stretch without progress of one log (the planner's goal 0 only)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    ns = lambda t: t.sec * 1_000_000_000 + t.nanosec  # noqa: E731
    poses, stats = {}, []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, m in reader.iter_decoded_messages(topics=["/robot_state", "/solver_stats"]):
            if channel.topic == "/robot_state":
                poses[ns(m.header.stamp)] = (np.array(m.p_world_ee), np.array(m.theta_world_ee).reshape(3, 3, order="F"))
            elif m.status != HELD_STATUS:
                stats.append(m)
    if not stats:
        return {"file": str(path), "solves": 0, "events": [], "longest_without_progress_s": 0.0, "at_t_s": None}
    sup = ProgressSupervisor(progress, convergence.position_threshold_m, convergence.orientation_threshold)
    t0 = ns(stats[0].state_stamp)
    longest, at = 0.0, None
    events = []
    for m in stats:
        stamp = ns(m.state_stamp)
        p, R = poses.get(stamp, (np.full(3, np.nan), np.eye(3)))
        for e in sup.update(ProgressSample(stamp, m.position_error_m, m.orientation_error, m.fallback == 0,
                                           m.status_text, p, R, 0, bool(m.converged))):
            events.append(f"{e.kind} {e.detail(t0)}")
        if sup.since_progress_s() > longest:
            longest, at = sup.since_progress_s(), (stamp - t0) * 1e-9
    return {"file": str(path), "solves": len(stats), "events": events, "longest_without_progress_s": longest,
            "at_t_s": at, "final_phase": sup.phase}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mmpc.tools.progress_replay", description=__doc__.split("\n")[0])
    parser.add_argument("logs", nargs="+", type=Path, help="MCAP logs of runs (mmpc scenarios, mmpc launch)")
    parser.add_argument("--launch-file", type=Path, default=LAUNCH_DIR / "default.yaml",
                        help="whose planner's progress/convergence parameters to use (default launch_configs/default.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a progress parameter, e.g. stuck_after_s=10 (repeatable)")
    args = parser.parse_args(argv)
    progress, convergence = planner_settings(args.launch_file)
    if args.set:
        progress = dataclasses.replace(progress, **config.parse_set(args.set))
    print(f"progress: stuck_after_s {progress.stuck_after_s:g}, min_improvement_rel {progress.min_improvement_rel:g}, "
          f"min_improvement_m {progress.min_improvement_m:g}; thresholds {convergence.position_threshold_m:g} m, "
          f"E^theta {convergence.orientation_threshold:g}")
    for path in args.logs:
        r = replay(path, progress, convergence)
        for e in r["events"]:
            print(f"{path.name}: {e}")
        at = "" if r["at_t_s"] is None else f" (ending t={r['at_t_s']:.2f} s)"
        print(f"{path.name}: {r['solves']} solves, longest without progress {r['longest_without_progress_s']:.2f} s"
              f"{at}, {len(r['events'])} events, final phase {r.get('final_phase', '-')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
