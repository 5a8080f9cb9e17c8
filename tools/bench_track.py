"""``mmpc bench --track``: trajectory tracking through the whole stack, the preview against the moving point.

    mmpc bench --track                                    # both shipped files, lockstep and realtime
    mmpc bench --track --modes lockstep --files launch_configs/track_circle.yaml --out runs/track
    mmpc bench --track --modes lockstep --set nodes.planner.params.nmpc.R=1.0   # the paper's control weight

Each launch file (default ``launch_configs/track_circle.yaml`` and ``track_line.yaml``) runs in each
timing mode twice, with the planner's ``tracking.preview`` true (stage j of the OCP gets r(t_k + j
tau)) and false (every stage gets r(t_k): the moving point), like ``mmpc scenarios`` runs a file (a
free port, the log ``DIR/<name>.mcap``, the launcher's output ``DIR/<name>.log``; run names
``<file>_<mode>_preview`` / ``_no_preview``). The errors are read back from each log by
:mod:`mmpc.tools.tracking`: the plant's ground truth against the trajectory in force, after the
first pass (RMS and max |e_p|, RMS and max E^theta = 3 - tr(R R_r^T), eq. 16), with the planner's
solve times over the trajectory. One table at the end, the two variants side by side, and the ratio
of their RMS position errors. Exit code 0 when every run gave its figures, 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from mmpc.paths import LAUNCH_DIR

if TYPE_CHECKING:
    from mmpc.tools import tracking  # imported when run: the command line stays light

__all__ = ["DEFAULT_FILES", "run_track", "table_text"]

DEFAULT_FILES = (LAUNCH_DIR / "track_circle.yaml", LAUNCH_DIR / "track_line.yaml")
DEFAULT_OUT = Path("runs/track")
MODES = ("lockstep", "realtime")


def run_track(files, modes, out: Path, seed: int | None = None, extra_sets=(), progress=sys.stderr,
              from_logs: bool = False) -> list[tuple[str, str, tracking.TrackingSummary | str]]:
    """[(file stem, mode, TrackingSummary or the error text)], preview then no preview for each file and mode
    (``from_logs``: no run, the logs already in ``out`` read again)."""
    from mmpc import config
    from mmpc.runtime.launch_file import load_launch_file
    from mmpc.runtime.processes import free_port
    from mmpc.tools import scenarios, tracking

    out.mkdir(parents=True, exist_ok=True)
    results: list[tuple[str, str, tracking.TrackingSummary | str]] = []
    for f in files:
        f = Path(f)
        for mode in modes:
            for preview in (True, False):
                name = f"{f.stem}_{mode}_{'preview' if preview else 'no_preview'}"
                if from_logs:
                    try:
                        result = tracking.tracking_summary(out / f"{name}.mcap", name=name) or f"{name}: no trajectory"
                    except Exception as exc:  # noqa: BLE001 - a missing log: its row says so
                        result = str(exc)
                    results.append((f.stem, mode, result))
                    continue
                req = scenarios.RunRequest(name, f)
                sets = scenarios._overrides(req, out, mode=mode, seed=seed, time_limit_s=None, wall_limit_s=None,
                                            port=free_port(),
                                            extra=[*extra_sets, f"nodes.planner.params.tracking.preview={str(preview).lower()}"])
                plan = load_launch_file(f, overrides=config.parse_set(sets))
                run = scenarios.run_one(req, plan, sets, out, scenarios.POS_TOL_M, scenarios.ORI_TOL)[0]
                try:
                    summary = tracking.tracking_summary(run.mcap, name=name) if not run.error else None
                    result = summary if summary is not None else (run.error or f"{run.mcap}: no trajectory tracked")
                except Exception as exc:  # noqa: BLE001 - one bad run still gives the others' rows
                    result = str(exc)
                results.append((f.stem, mode, result))
                if progress is not None:
                    text = (result if isinstance(result, str) else
                            f"RMS e_p {result.rms_position_error_m * 1e3:.2f} mm, max {result.max_position_error_m * 1e3:.2f} mm, "
                            f"RMS E^theta {result.rms_orientation_error:.2e}")
                    print(f"{name}: {text} ({run.wall_s:.0f} s wall, {run.stop})", file=progress, flush=True)
    return results


def table_text(results) -> str:
    """Preview and no preview side by side, one row a file and mode."""
    head = ["file", "mode", "preview: RMS / max e_p mm", "RMS / max E^theta", "solve mean / max ms", "watchdog stops",
            "no preview: RMS / max e_p mm", "RMS / max E^theta", "solve mean / max ms", "watchdog stops", "RMS e_p ratio"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    by_key: dict[tuple[str, str], list] = {}
    for stem, mode, r in results:
        by_key.setdefault((stem, mode), []).append(r)

    def cells(r) -> list[str]:
        if isinstance(r, str):
            return [f"failed: {r}", "", "", ""]
        solve = "n/a" if r.solve_time_mean_s is None else f"{r.solve_time_mean_s * 1e3:.1f} / {r.solve_time_max_s * 1e3:.1f}"
        return [f"{r.rms_position_error_m * 1e3:.2f} / {r.max_position_error_m * 1e3:.2f}",
                f"{r.rms_orientation_error:.1e} / {r.max_orientation_error:.1e}", solve, str(r.watchdog_stops)]

    for (stem, mode), (a, b) in by_key.items():
        ratio = ("" if isinstance(a, str) or isinstance(b, str) or a.rms_position_error_m == 0
                 else f"{b.rms_position_error_m / a.rms_position_error_m:.1f}x")
        lines.append("| " + " | ".join([stem, mode, *cells(a), *cells(b), ratio]) + " |")
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--files", nargs="+", type=Path, default=list(DEFAULT_FILES), help="launch files with a trajectory")
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES), help="timing modes (default both)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"logs and tables (default {DEFAULT_OUT})")
    parser.add_argument("--seed", type=int, default=None, help="the plant's noise seed (default: the file's)")
    parser.add_argument("--from-logs", action="store_true", help="run nothing: the table again from the logs in --out")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="a launch-file override for every run (as `mmpc launch --set`)")


def run(args: argparse.Namespace) -> int:
    results = run_track(args.files, args.modes, args.out, args.seed, args.sets, from_logs=args.from_logs)
    text = table_text(results)
    print(text, end="")
    (args.out / "track.md").write_text(text)
    (args.out / "track.json").write_text(json.dumps(
        [{"file": s, "mode": m, **(asdict(r) if not isinstance(r, str) else {"error": r})} for s, m, r in results],
        indent=2) + "\n")
    return 0 if all(not isinstance(r, str) for _, _, r in results) else 1
