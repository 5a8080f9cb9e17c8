"""``mmpc scenarios``: the paper's Table 1 through the whole multiprocess system, one table at the end.

    mmpc scenarios                               # all eight, as their launch files say (lockstep)
    mmpc scenarios --only 1,3 --out runs/s13     # a few; logs, figures and tables in runs/s13
    mmpc scenarios --only 1 --mode realtime      # paced to the wall clock: solve times matter
    mmpc scenarios my_run.yaml --json            # any launch file; the table as JSON on stdout
    mmpc scenarios launch_configs/pedestal.yaml --only 1-8   # a file once a scenario (its `scenario` key set)

Each scenario is ``launch_configs/scenario_<id>.yaml`` (a file of your own works the same way),
run by the launcher (``mmpc launch``: router, logger, planner, estimator, plant, each its own
process) on a free local port, with a few keys set for the run (``--set`` of ``mmpc launch``):

- ``timing`` (``--mode``), ``seed`` (``--seed``), the plant's ``stop_after_s`` (``--time-limit-s``,
  simulated time), the logger's file ``DIR/<name>.mcap`` and its ``launch_config``.

A run ends when the planner publishes ``converged`` or ``gave_up`` (the launch files'
``stop_on_event``: its progress supervision found no way closer to the goal, see
nodes/planner/README.md) or when the plant, at the time limit, publishes ``finished`` and
ends (a required node ending ends the run). The launcher's output goes to
``DIR/<name>.log``, one progress line per scenario to the terminal. Then every number of the
table is read back from the MCAP files with the report module (``mmpc.tools.report``:
``load_run`` + ``summarize``, the plant's ground truth and the planner's ``solver_stats``),
which also writes the figures and its own summary into DIR, so the table and the figures
agree. The paper's row (61 / 130 / 23.9 ms, all eight converged) is printed beneath.

"converged" is the report's: at the end of the run the plant's true end-effector error is
within ``--pos-tol-m`` (1 mm) and ``--ori-tol`` (E^theta 1e-5, eq. 16), the paper's thresholds;
the settling time is the first time after which every ground-truth sample stays within both.
A run that did not converge shows what the planner said instead of a bare "no": ``unreachable``
(it gave up: ``gave_up``) or ``stuck`` (a ``stuck`` event, then the time limit during the
recovery), from the report's ``planner_outcome``.
The planner decides on its own feedback (the estimator's), which is why the launch files make
its thresholds tighter (see launch_configs/common.yaml).

The goal judged is the one the planner pursued (its ``goal/active`` in the log: a launch-file
override of its goal counts, not Table 1's reference of the scenario number). A run whose goal
changed (a ``reference`` published during it, e.g. ``mmpc goal``) has one row a goal, named
``<run> goal <k>``, each with its own convergence, settling time (from when it was given) and
final errors; the run's columns sit on its last row; the JSON's ``summary.goals`` lists them, and
the run counts as converged only when every goal did (``superseded``: replaced before it had).

Exit code: 0 when every run ended cleanly and converged, 1 otherwise, 2 for bad arguments or
an invalid launch file (every file is validated before the first run starts).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

from mmpc import config
from mmpc.errors import ConfigError
from mmpc.paths import LAUNCH_DIR
from mmpc.runtime.launch_file import SHARED_SETTINGS, LaunchPlan, check_shared_settings, load_launch_file  # noqa: F401 - re-exported
from mmpc.runtime.processes import free_port, mmpc_command
from mmpc.tools.report import ORI_TOL, POS_TOL_M, violations_cell  # the thresholds and the column, defined once

__all__ = ["PAPER", "ScenarioRun", "RunRequest", "scenario_file", "parse_only", "check_shared_settings",
           "requests_for", "run_scenarios", "table_text", "results_json", "read_events"]

SCENARIO_IDS = tuple(range(1, 9))
DEFAULT_OUT = Path("runs/scenarios")
DEFAULT_TIME_LIMIT_S = 180.0  # simulated: the "converged within 180 s"
_STOP_GRACE_S = 60.0  # after Ctrl-C, how long the launcher may take to stop its nodes


@dataclass(frozen=True)
class PaperFigures:
    """What the paper reports for its eight runs (Section 4): CasADi + IPOPT, Core i7 2.1 GHz."""

    solve_time_mean_ms: float = 61.0
    solve_time_max_ms: float = 130.0
    solve_time_std_ms: float = 23.9
    converged: str = "all 8"


PAPER = PaperFigures()


# --------------------------------------------------------------------------- what to run
@dataclass(frozen=True)
class RunRequest:
    """One launch file to run, under the name its files get in DIR."""

    name: str  # "scenario_3", or a user file's stem (``<stem>_<id>`` when run for several scenarios)
    launch_file: Path
    sets: tuple[str, ...] = ()  # launch-file overrides of this run alone (``scenario=<id>``)


def scenario_file(scenario_id: int) -> Path:
    """The shipped launch file of Table 1's scenario ``scenario_id``."""
    return LAUNCH_DIR / f"scenario_{scenario_id}.yaml"


def parse_only(text: str) -> list[int]:
    """``"1,3,5-8"`` -> ``[1, 3, 5, 6, 7, 8]`` (ids of Table 1, each once, in the order given)."""
    ids: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        lo, sep, hi = part.partition("-")
        try:
            span = range(int(lo), int(hi) + 1) if sep else [int(part)]
        except ValueError:
            raise ConfigError(f"--only '{text}': expected scenario ids like 1,3 or 2-5, got '{part}'") from None
        for i in span:
            if i not in SCENARIO_IDS:
                raise ConfigError(f"--only '{text}': scenario {i} is not in Table 1 (ids 1 to 8)")
            if i not in ids:
                ids.append(i)
    if not ids:
        raise ConfigError(f"--only '{text}': expected at least one scenario id")
    return ids


def requests_for(files: list[Path] | None = None, only: list[int] | None = None) -> list[RunRequest]:
    """Launch files given by the user, else the shipped scenario files (``only`` or all eight).

    Files with ``only``: each file once a scenario id, its top-level ``scenario`` set to it
    (``--set scenario=<id>``), named ``<stem>_<id>`` (``pedestal_3``)."""
    if files:
        stems = [Path(f).stem for f in files]
        dupes = sorted({s for s in stems if stems.count(s) > 1})
        if dupes:
            raise ConfigError(f"launch files: two files named {dupes[0]}.yaml would write the same log; rename one")
        if only:
            return [RunRequest(f"{Path(f).stem}_{i}", Path(f), (f"scenario={i}",)) for f in files for i in only]
        return [RunRequest(Path(f).stem, Path(f)) for f in files]
    return [RunRequest(f"scenario_{i}", scenario_file(i)) for i in (only or SCENARIO_IDS)]


# --------------------------------------------------------------------------- one run
@dataclass
class ScenarioRun:
    """What one run left behind and what its log says."""

    name: str
    launch_file: str
    mcap: str
    log: str
    timing: str
    seed: int
    exit_code: int | None = None  # the launcher's (0 clean, 1 a node failed, 2 invalid file)
    wall_s: float | None = None
    stop: str = ""  # "converged t=64.05s", "gave up t=33.0s", "time limit", "exit 1", "interrupted"
    summary: dict | None = None  # mmpc.tools.report.RunSummary as a dict (None: no readable log)
    error: str | None = None  # why there is no summary

    @property
    def converged(self) -> bool:
        """Every goal the planner pursued converged (a superseded goal did not)."""
        if not self.summary:
            return False
        goals = self.summary.get("goals") or []
        return bool(self.summary["converged"]) and all(g["converged"] for g in goals)

    @property
    def outcome(self) -> str:
        """The table's converged column: yes, or what the planner said (unreachable, stuck), else no."""
        if self.converged:
            return "yes"
        return (self.summary or {}).get("planner_outcome") or "no"

    @property
    def ok(self) -> bool:
        return self.exit_code == 0 and self.converged


def _instances(req: RunRequest) -> tuple[str, list[str]]:
    """The logger's instance name and the plants' (a file of several robots has one plant each)."""
    try:
        plan = load_launch_file(req.launch_file)
    except ConfigError:
        return "logger", ["plant"]  # the full validation below says what is wrong
    loggers = [n.name for n in plan.nodes if n.kind == "logger"]
    return (loggers[0] if loggers else "logger"), ([n.name for n in plan.nodes if n.kind == "plant"] or ["plant"])


def _overrides(req: RunRequest, out: Path, *, mode: str | None, seed: int | None, time_limit_s: float | None,
               wall_limit_s: float | None, port: int, extra: list[str]) -> list[str]:
    """``--set`` items for this run (values as JSON, which the launcher's YAML parser reads)."""
    logger, plants = _instances(req)
    sets = [f"router.endpoint={json.dumps(f'tcp/127.0.0.1:{port}')}",
            f"nodes.{logger}.params.out={json.dumps(str(out / f'{req.name}.mcap'))}",
            f"nodes.{logger}.params.launch_config={json.dumps(str(req.launch_file.resolve()))}"]
    if mode is not None:
        sets.append(f"timing={mode}")
    if seed is not None:
        sets.append(f"seed={int(seed)}")
    if time_limit_s is not None:
        sets += [f"nodes.{plant}.params.stop_after_s={float(time_limit_s)!r}" for plant in plants]
    if wall_limit_s is not None:
        sets.append(f"duration_s={float(wall_limit_s)!r}")
    return sets + list(req.sets) + list(extra)


def read_events(mcap_path: Path, robot: str | None = None) -> list[str]:
    """The ``events`` strings recorded in a log (``robot``: that robot's, in a file of several), in arrival order."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from mmpc.msgs import topics

    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        name = (f"/{robot}" if robot else "") + topics.topic("events").ros_name
        return [msg.data for _, _, _, msg in reader.iter_decoded_messages(topics=[name])]


def _stop_reason(events: list[str], exit_code: int | None) -> str:
    for e in events:
        word, _, detail = e.partition(" ")
        if word in ("converged", "gave_up"):
            t = next((d for d in detail.split() if d.startswith("t=")), "")
            return f"{word.replace('_', ' ')} {t}".strip()
    if any(e.split(" ", 1)[0] == "finished" for e in events):
        return "time limit"
    return f"exit {exit_code}"


def _launch(argv: list[str], log_path: Path) -> tuple[int, bool]:
    """Run the launcher, its output to ``log_path``; (exit code, interrupted). Ctrl-C / SIGTERM stop it cleanly."""
    interrupted = False

    def on_term(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    with open(log_path, "w") as log:
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            code = proc.wait()
        except KeyboardInterrupt:
            interrupted = True
            proc.send_signal(signal.SIGINT)  # the terminal's Ctrl-C reached it too; SIGTERM did not
            try:
                code = proc.wait(timeout=_STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                code = proc.wait()
        finally:
            signal.signal(signal.SIGTERM, previous)
    return code, interrupted


def run_one(req: RunRequest, plan: LaunchPlan, sets: list[str], out: Path, pos_tol_m: float, ori_tol: float) -> list[ScenarioRun]:
    """Run one validated launch file and read its log back: one result, or one a robot for a file of several."""
    from mmpc.tools import report

    mcap, log = out / f"{req.name}.mcap", out / f"{req.name}.log"
    for old in (mcap, log):  # DIR belongs to this command: a new run replaces the files of the last
        old.unlink(missing_ok=True)
    result = ScenarioRun(req.name, str(req.launch_file), str(mcap), str(log), plan.spec.timing, plan.spec.seed)
    t0 = time.monotonic()
    argv = mmpc_command("launch", str(req.launch_file), *[a for s in sets for a in ("--set", s)])
    result.exit_code, interrupted = _launch(argv, log)
    result.wall_s = time.monotonic() - t0
    if not mcap.is_file():
        result.error, result.stop = f"no log written (see {log})", "interrupted" if interrupted else f"exit {result.exit_code}"
        return [result]
    robots = report.robots_or_one(mcap)
    results = []
    for robot in robots:  # several robots in the file: one row each, from its own topics
        r = result if robot is None else dataclasses.replace(result, name=f"{req.name} {robot}")
        try:
            r.stop = "interrupted" if interrupted else _stop_reason(read_events(mcap, robot), r.exit_code)
            r.summary = asdict(report.summarize(report.load_run(mcap, name=r.name, robot=robot), pos_tol_m, ori_tol))
        except Exception as exc:  # noqa: BLE001 - a cut file (killed logger) still gets a row
            r.error = f"{mcap}: {exc}"
        results.append(r)
    return results


def run_scenarios(requests: list[RunRequest], out: Path, *, mode: str | None = None, seed: int | None = None,
                  time_limit_s: float | None = DEFAULT_TIME_LIMIT_S, wall_limit_s: float | None = None,
                  extra_sets: Sequence[str] = (), pos_tol_m: float = POS_TOL_M, ori_tol: float = ORI_TOL,
                  figures: bool = True, progress=None) -> list[ScenarioRun]:
    """Validate every request, then run them one after the other; figures and summaries into ``out``.

    ``progress`` (a text stream or None) gets one line per run.
    """
    planned = []
    for req in requests:  # everything is checked before the first run starts
        sets = _overrides(req, out, mode=mode, seed=seed, time_limit_s=time_limit_s, wall_limit_s=wall_limit_s,
                          port=0, extra=list(extra_sets))
        plan = load_launch_file(req.launch_file, overrides=config.parse_set(sets))  # shared settings checked there
        missing = {"logger", "plant"} - {n.kind for n in plan.nodes}
        if missing:
            raise ConfigError(f"{plan.path}: key 'nodes': expected a logger and a plant (the table is read from "
                              f"the log of the plant's ground truth), missing {', '.join(sorted(missing))}")
        planned.append((req, plan))
    out.mkdir(parents=True, exist_ok=True)
    results: list[ScenarioRun] = []
    say = (lambda text, end="\n": (progress.write(text + end), progress.flush())) if progress else (lambda *a, **k: None)
    for k, (req, plan) in enumerate(planned, 1):
        sets = _overrides(req, out, mode=mode, seed=seed, time_limit_s=time_limit_s, wall_limit_s=wall_limit_s,
                          port=free_port(), extra=list(extra_sets))
        say(f"[{k}/{len(planned)}] {req.name} ({plan.spec.timing}, seed {plan.spec.seed}) ... ", end="")
        rows = run_one(req, plan, sets, out, pos_tol_m, ori_tol)
        results += rows
        say("; ".join(_progress_text(r) for r in rows))
        if any(r.stop == "interrupted" for r in rows):
            break
    readable = list(dict.fromkeys(Path(r.mcap) for r in results if r.summary is not None))
    if figures and readable:
        from mmpc.tools import report

        report.write_report(readable, out, pos_tol_m, ori_tol)
    (out / "scenarios.md").write_text(table_text(results, pos_tol_m, ori_tol))
    (out / "scenarios.json").write_text(json.dumps(results_json(results, pos_tol_m, ori_tol), indent=2) + "\n")
    return results


def _progress_text(r: ScenarioRun) -> str:
    wall = f"{r.wall_s:.0f} s wall" if r.wall_s is not None else ""
    if r.summary is None:
        return f"{r.stop}, {r.error}; {wall}"
    s = r.summary
    verdict = "converged" if r.converged else f"NOT converged ({r.outcome})" if r.outcome != "no" else "NOT converged"
    return (f"{verdict} ({r.stop}), e_p {_mm(s['final_position_error_m'])} mm, E^theta "
            f"{_num(s['final_orientation_error'], '.1e')}, {s['solves']} solves; {wall} -> {r.mcap}")


# --------------------------------------------------------------------------- the table
def _num(x, spec: str, scale: float = 1.0) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return format(int(x), spec) if spec == "d" else format(x * scale, spec)


def _mm(x) -> str:
    return _num(x, ".3f", 1e3)


_HEAD = ["scenario", "timing", "converged", "settling s", "final e_p mm", "final E^theta", "solve mean ms",
         "solve max ms", "solve std ms", "deadline misses", "violations", "run ended", "wall s"]


def _row(r: ScenarioRun) -> list[str]:
    s = r.summary
    if s is None:
        return [r.name, r.timing, "no", "n/a", "n/a", "n/a", "n/a", "n/a", "n/a", "n/a", "n/a", r.stop,
                _num(r.wall_s, ".0f")]
    return [r.name, r.timing, r.outcome, _num(s["settling_time_s"], ".1f"),
            _mm(s["final_position_error_m"]), _num(s["final_orientation_error"], ".1e"),
            _num(s["solve_time_mean_s"], ".1f", 1e3), _num(s["solve_time_max_s"], ".1f", 1e3),
            _num(s["solve_time_std_s"], ".1f", 1e3), _num(s["deadline_misses"], "d"),
            violations_cell(s["constraint_violations"], s.get("violations_source"), s.get("contact_episodes")),
            r.stop, _num(r.wall_s, ".0f")]


def _goal_rows(r: ScenarioRun) -> list[list[str]]:
    """A run with several goals: one row a goal (its own convergence, settling from its start,
    final errors); the run's columns (solve times, misses, violations, end, wall) on the last."""
    run_row = _row(r)
    goals = (r.summary or {}).get("goals") or []
    if len(goals) <= 1:
        return [run_row]
    rows = []
    for g in goals:
        rows.append([f"{r.name} goal {g['index']}", r.timing, g["outcome"], _num(g["settling_time_s"], ".1f"),
                     _mm(g["final_position_error_m"]), _num(g["final_orientation_error"], ".1e")] + [""] * 7)
    rows[-1][6:] = run_row[6:]
    return rows


def table_text(results: list[ScenarioRun], pos_tol_m: float = POS_TOL_M, ori_tol: float = ORI_TOL) -> str:
    """The Markdown table of the runs (one row a goal when a run had several), the paper's row
    beneath, and what the columns mean."""
    rows = [row for r in results for row in _goal_rows(r)]
    p = PAPER
    rows.append(["paper (Sec. 4)", "", p.converged, "", "< 1", "< 1e-5", f"{p.solve_time_mean_ms:g}",
                 f"{p.solve_time_max_ms:g}", f"{p.solve_time_std_ms:g}", "", "", "", ""])
    width = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(_HEAD)]
    fmt = lambda cells: "| " + " | ".join(c.ljust(w) for c, w in zip(cells, width)) + " |"  # noqa: E731
    lines = [fmt(_HEAD), "|" + "|".join("-" * (w + 2) for w in width) + "|", *map(fmt, rows)]
    summaries = [(r.name, r.summary) for r in results if r.summary]
    lines += ["", f"{sum(r.converged for r in results)} of {len(results)} converged: at the end of the run the plant's "
              f"true end-effector error is below {pos_tol_m * 1e3:g} mm and E^theta below {ori_tol:g} (eq. 16); "
              "settling: simulated time after which it stays within both. Solve times: the planner's "
              "solver_stats (the paper: CasADi + IPOPT on a Core i7 2.1 GHz). Violations: the plant's count of "
              "entries into violation of a constraint (joint positions and speeds, wheel speeds, end-effector box, "
              "manipulability, contacts: shown apart, one a pair entering contact), checked on the true state."]
    lost = [f"{name}: {summary['messages_lost']}" for name, summary in summaries if summary.get("messages_lost")]
    if lost:
        lines.append("Messages lost (logger sequence gaps): " + ", ".join(lost) + ".")
    if any(len((r.summary or {}).get("goals") or []) > 1 for r in results):
        lines.append("A run with several goals has one row a goal, each judged on the ground truth while it was in "
                     "force (settling from when it was given; `superseded`: replaced before it converged); "
                     "the run's columns are on its last row.")
    for r in results:
        for g in ((r.summary or {}).get("goals") or [])[:-1]:
            if g["outcome"] in ("stuck", "unreachable"):
                lines.append(f"{r.name} goal {g['index']}: {g['outcome']}: {g['planner_outcome_detail']}")
        if r.outcome in ("stuck", "unreachable") and r.summary is not None:  # the outcome comes from the summary
            lines.append(f"{r.name}: {r.outcome}: {r.summary['planner_outcome_detail']}")
        if r.error:
            lines.append(f"{r.name}: {r.error}")
    return "\n".join(lines) + "\n"


def results_json(results: list[ScenarioRun], pos_tol_m: float = POS_TOL_M, ori_tol: float = ORI_TOL) -> dict:
    return {"pos_tol_m": pos_tol_m, "ori_tol": ori_tol, "paper": asdict(PAPER),
            "converged": sum(r.converged for r in results),
            "runs": [{**asdict(r), "converged": r.converged, "outcome": r.outcome} for r in results]}


# --------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="*", type=Path, metavar="FILE.yaml",
                        help="launch files to run instead of the shipped scenario_<id>.yaml files")
    parser.add_argument("--only", metavar="IDS", help="Table 1 scenarios to run, e.g. 1,3 or 2-5 (default: all); "
                        "with launch files: each file once a scenario, its `scenario` key set to the id")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), help="timing (default: the launch file's, lockstep)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"folder for logs, figures and tables (default {DEFAULT_OUT})")
    parser.add_argument("--json", action="store_true", help="print the results as JSON (progress lines go to stderr)")
    parser.add_argument("--time-limit-s", type=float, default=DEFAULT_TIME_LIMIT_S, metavar="S",
                        help=f"end a run after S s of simulated time (default {DEFAULT_TIME_LIMIT_S:g})")
    parser.add_argument("--wall-limit-s", type=float, metavar="S",
                        help="end a run after S s of wall time (default: the launch file's duration_s)")
    parser.add_argument("--seed", type=int, help="the run's seed (default: the launch file's)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="extra launch-file override for every run, as `mmpc launch --set` (repeatable)")
    parser.add_argument("--pos-tol-m", type=float, default=POS_TOL_M,
                        help=f"convergence: final |e_p| at the plant, m (default {POS_TOL_M:g})")
    parser.add_argument("--ori-tol", type=float, default=ORI_TOL, help=f"convergence: final E^theta at the plant (default {ORI_TOL:g})")
    parser.add_argument("--no-figures", action="store_true", help="skip the report's figures (tables only)")


def run(args: argparse.Namespace) -> int:
    only = parse_only(args.only) if args.only is not None else None
    for name in ("time_limit_s", "wall_limit_s", "pos_tol_m", "ori_tol"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ConfigError(f"--{name.replace('_', '-')}: expected a number > 0, got {v}")
    progress = sys.stderr if args.json else sys.stdout
    results = run_scenarios(requests_for(args.files, only), args.out, mode=args.mode, seed=args.seed,
                            time_limit_s=args.time_limit_s, wall_limit_s=args.wall_limit_s, extra_sets=args.set,
                            pos_tol_m=args.pos_tol_m, ori_tol=args.ori_tol, figures=not args.no_figures,
                            progress=progress)
    if args.json:
        print(json.dumps(results_json(results, args.pos_tol_m, args.ori_tol), indent=2))
    else:
        print()
        print(table_text(results, args.pos_tol_m, args.ori_tol), end="")
        print(f"logs, figures (ee_path.png, position_error.png, orientation_error.png, solve_time.png) and tables "
              f"(scenarios.md, summary.md) in {args.out}/")
    if any(r.stop == "interrupted" for r in results):
        return 130
    return 0 if results and all(r.ok for r in results) else 1
