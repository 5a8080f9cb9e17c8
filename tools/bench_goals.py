"""``mmpc bench --goals FILE``: a goal set (``mmpc.tools.goals``) through the whole stack, one run a goal.

    mmpc bench --goals launch_configs/goals/random_1.yaml                  # every goal, lockstep
    mmpc bench --goals launch_configs/goals/random_1.yaml --limit 10 --out runs/goals
    mmpc bench --goals launch_configs/goals/random_1.yaml --only 4,6 --set nodes.planner.params.nmpc.S_p=50

Each goal runs its start scenario's shipped launch file (``launch_configs/scenario_<start>.yaml``:
router, logger, planner, estimator, plant) with the planner's first goal overridden
(``--set nodes.planner.params.goal.p_world_m=[...]``, ``goal.zyx_rad``) and, for the
``pedestal`` set, every node's ``variant`` set (the plant then starts from that variant's
stored Table 1 start); the run's other keys as ``mmpc scenarios`` sets them
(``mmpc.tools.scenarios``: a free port, the log, the seed, the 180 s simulated limit).

Judged against THE GOAL, not against Table 1's reference of the start scenario (which
``mmpc.tools.report`` would use for a run without a ``reference`` sample: issue 17):
:func:`judge_against_goal` measures the plant's ground truth (``/ground_truth/ee_pose``)
against the goal with the report's own summary (1 mm, E^theta 1e-5, eq. 16; settling time).
Per goal: converged, settling time, final errors, the plant's violations, the planner's failed
solves (commands from a fallback: the shifted tail or zero) and its last status. The summary:
the rate converged, each failure with the planner's last status and events (``stuck``, ...).
Exit code 0 when every goal converged, 1 otherwise.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from mmpc.errors import ConfigError
from mmpc.model.pose import rot_zyx
from mmpc.planner.progress import HELD_STATUS  # light: not the NMPC
from mmpc.tools.report import ORI_TOL, POS_TOL_M

if TYPE_CHECKING:
    from mmpc.runtime.launch_file import LaunchPlan
    from mmpc.tools.scenarios import RunRequest

__all__ = ["judge_against_goal", "path_contacts", "closing", "PlannerRecord", "planner_record", "GoalRun", "goal_sets",
           "judge_log", "run_goals", "select_goals", "table_text", "FAILURE_KINDS", "end_constraints", "last_arm_q"]

DEFAULT_OUT = Path("runs/goals")
CLOSING_WINDOW_S = 30.0     # the last stretch of a run over which ``closing`` measures the position error's trend
CLOSING_MAX_HALVING_S = 300.0   # ... and a halving time above this is not closing (a plateau, noise)
FROZEN_FRACTION = 0.9       # a run whose solves failed at least this often is "frozen" (issue 18's freeze)

#: What a goal's run came to (``GoalRun.kind``), the first that applies, in this order:
FAILURE_KINDS = {
    "error": "the run or its log could not be judged",
    "contact": "the ground truth put into the exact shapes, or the plant, saw two bodies overlap",
    "violation": "the plant counted a violation of another constraint (joint, speed, box, det(J J^T))",
    "frozen": f"at least {FROZEN_FRACTION:.0%} of the solves failed (the fallback command was sent)",
    "gave up": "the planner said it cannot reach the goal (progress supervision: gave_up)",
    "stuck": "the planner said it was stuck (a stuck event no recovery or convergence followed)",
    "slow": "the time limit came while the true position error was still closing (halving time given)",
    "stalled": "the time limit came with the true position error no longer closing",
    "converged": "converged, no violation, no contact",
}


# --------------------------------------------------------------------------- judging a log
def judge_against_goal(run, p_goal, R_goal, pos_tol_m: float = POS_TOL_M, ori_tol: float = ORI_TOL):
    """The report's summary (``mmpc.tools.report.summarize``) of ``run`` (a ``RunLog``) with every
    ground-truth sample measured against the goal (p_goal, R_goal) instead of the log's reference.

    The one function to move into the report when it learns the goals a run pursued (issue 17)."""
    from mmpc.tools import report

    n = len(run.t_s)
    judged = dataclasses.replace(run, p_ref=np.tile(np.asarray(p_goal, float), (n, 1)),
                                 R_ref=np.tile(np.asarray(R_goal, float), (n, 1, 1)), reference_source="goal")
    return report.summarize(judged, pos_tol_m, ori_tol)


@dataclass
class PlannerRecord:
    """What the planner's solver_stats say of a run."""

    solves: int = 0
    failed: int = 0                                    # commands from a fallback (shifted tail or zero)
    held: int = 0                                      # periods held at rest after giving up (no solve)
    zero_commands: int = 0
    last_status: str = ""                              # the last solve's status_text
    last_failure: str = ""                             # the last failed solve's status_text
    failure_reasons: dict[str, int] = field(default_factory=dict)   # status_text -> count (top 3)


def planner_record(mcap_path: str | Path) -> PlannerRecord:
    """Failed solves and statuses from the log's ``solver_stats``."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from mmpc.msgs import topics

    rec, reasons = PlannerRecord(), Counter[str]()
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=[topics.topic("solver_stats").ros_name]):
            rec.last_status = msg.status_text
            if msg.status == HELD_STATUS:          # gave up: held at rest without a solve (not a failed solve)
                rec.held += 1
                continue
            rec.solves += 1
            if msg.fallback != 0:
                rec.failed += 1
                rec.zero_commands += msg.fallback == 2
                rec.last_failure = msg.status_text
                reasons[msg.status_text] += 1
    rec.failure_reasons = dict(reasons.most_common(3))
    return rec


def path_contacts(mcap_path: str | Path, variant: str = "paper", every_s: float = 0.1) -> tuple[int, int, str]:
    """Contacts along a run with the exact shapes, from the log alone: the plant's ground-truth
    base pose and joint states, every ``every_s`` of stamp time, put into a standalone
    ``ContactChecker`` (independent of whether the plant's monitor counts contacts).
    (samples checked, samples in contact, the deepest contact seen or "")."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from mmpc.model.robot import cached_robot
    from mmpc.msgs import topics
    from mmpc.plant.contacts import ContactChecker

    names = cached_robot(variant).arm_joint_names
    t_base, t_joint = topics.topic("ground_truth/base_pose").ros_name, topics.topic("joint_states").ros_name
    base, checked, touching, deepest, next_t = None, 0, 0, None, -math.inf
    checker = ContactChecker.standalone(variant)
    try:
        with open(mcap_path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, _, msg in reader.iter_decoded_messages(topics=[t_base, t_joint]):
                if channel.topic == t_base:
                    o = msg.pose.orientation
                    yaw = math.atan2(2 * (o.w * o.z + o.x * o.y), 1 - 2 * (o.y * o.y + o.z * o.z))
                    base = (msg.pose.position.x, msg.pose.position.y, yaw)
                    continue
                t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                if base is None or t < next_t:
                    continue
                pos = dict(zip(msg.name, msg.position))
                if not all(n in pos for n in names):
                    continue
                next_t = t + every_s
                checker.set_configuration([pos[n] for n in names], base_pose=base)
                found = checker.contacts(tol_m=0.0)
                checked += 1
                if found:
                    touching += 1
                    if deepest is None or found[0].depth_m > deepest.depth_m:
                        deepest = found[0]
    finally:
        checker.close()
    return checked, touching, "" if deepest is None else str(deepest)


def closing(t_s, e_p_m, window_s: float = CLOSING_WINDOW_S) -> float | None:
    """The position error's halving time over the last ``window_s`` of a run, s (its log-linear
    trend: e(t) ~ e0 2^(-t / T)); None when it does not halve within ``CLOSING_MAX_HALVING_S``
    there (flat or growing) or the run is shorter."""
    t, e = np.asarray(t_s, float), np.asarray(e_p_m, float)
    if len(t) < 2 or t[-1] - t[0] < window_s:
        return None
    sel = (t >= t[-1] - window_s) & np.isfinite(e) & (e > 0)
    if np.count_nonzero(sel) < 2:
        return None
    slope = np.polyfit(t[sel], np.log2(e[sel]), 1)[0]      # log2 e per second
    return float(-1.0 / slope) if slope < -1.0 / CLOSING_MAX_HALVING_S else None


@functools.lru_cache(maxsize=2)
def _ocp_rows(variant: str):
    """(NmpcConfig, CollisionRows) of the shipped OCP for a variant (built once: a few seconds)."""
    from mmpc.model.collision import collision_model
    from mmpc.model.symbolic import symbolic_kinematics
    from mmpc.nmpc.collision_rows import CollisionRows
    from mmpc.tools.goals import shipped_nmpc_config

    cfg = shipped_nmpc_config()
    return cfg, CollisionRows(collision_model(variant), symbolic_kinematics(variant), cfg.collision_margin_m,
                              cfg.collision_self_margin_m)


def end_constraints(q, variant: str = "paper", tol_rad: float = 1e-3, tol_cm: float = 0.05) -> list[str]:
    """The OCP's constraints active at the arm configuration ``q`` (a run's last joint state): joints
    within ``tol_rad`` of a limit, det(J J^T) within 2 % of the OCP's stage threshold (eq. 15e), the
    collision rows of the robot's own body within ``tol_cm`` of their margin (``mmpc.nmpc.collision_rows``)."""
    from mmpc.model.robot import cached_robot

    robot = cached_robot(variant)
    cfg, rows = _ocp_rows(variant)
    q = np.asarray(q, float)
    out = [f"q{i + 1} at its {'lower' if q[i] - lo < hi - q[i] else 'upper'} limit {q[i]:+.3f}"
           for i, (lo, hi) in enumerate(zip(robot.q_lower, robot.q_upper)) if min(q[i] - lo, hi - q[i]) < tol_rad]
    det = float(robot.manipulability(q))
    if det < 1.02 * cfg.singularity_threshold:
        out.append(f"det(J J^T) {det:.2e} at the OCP's bound {cfg.singularity_threshold:.0e}")
    clear = rows.self_clearances([q])[0]
    out += [f"{rows.labels[i]} on its row ({clear[i]:+.2f} cm)" for i in np.argsort(clear) if clear[i] < tol_cm]
    return out


def last_arm_q(mcap_path: str | Path, variant: str = "paper") -> np.ndarray | None:
    """The plant's last arm joint positions in the log (``joint_states``), rad."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from mmpc.model.robot import cached_robot
    from mmpc.msgs import topics

    names, last = cached_robot(variant).arm_joint_names, None
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=[topics.topic("joint_states").ros_name]):
            pos = dict(zip(msg.name, msg.position))
            if all(n in pos for n in names):
                last = pos
    return None if last is None else np.array([last[n] for n in names])


# --------------------------------------------------------------------------- the runs
@dataclass
class GoalRun:
    """One goal's run and its verdict."""

    goal_id: int
    start_scenario: int
    p_world_m: list[float]
    zyx_rad: list[float]
    mcap: str
    stop: str = ""                     # the launcher's end: "converged t=..", "time limit", "exit N"
    exit_code: int | None = None
    wall_s: float | None = None
    converged: bool = False
    settling_time_s: float | None = None
    final_position_error_m: float | None = None
    final_orientation_error: float | None = None
    violations: int | None = None
    violations_detail: dict | None = None
    contact_samples: int | None = None  # samples (10 Hz) of the run with a contact, exact shapes (path_contacts)
    deepest_contact: str = ""
    halving_s: float | None = None      # the true position error's halving time over the run's last 30 s (closing)
    active_at_end: list[str] = field(default_factory=list)   # the OCP's constraints active at the last joint state
    planner: PlannerRecord | None = None
    events: list[str] = field(default_factory=list)   # the planner's notable events (stuck, goal_rejected, ...)
    error: str | None = None

    @property
    def kind(self) -> str:
        """What the run came to: a key of ``FAILURE_KINDS`` (the first that applies)."""
        p = self.planner or PlannerRecord()
        words = [e.split(" ", 1)[0] for e in self.events]
        if self.error:
            return "error"
        if self.contact_samples or (self.violations_detail or {}).get("violation.contact.episodes"):
            return "contact"
        if self.violations:
            return "violation"
        if self.converged:
            return "converged"
        if p.solves and p.failed >= FROZEN_FRACTION * p.solves:
            return "frozen"
        if "gave_up" in words:
            return "gave up"
        last_stuck = max((i for i, w in enumerate(words) if w == "stuck"), default=None)
        if last_stuck is not None and not any(w in ("recovered", "converged") for w in words[last_stuck:]):
            return "stuck"
        return "slow" if self.halving_s is not None else "stalled"

    def why(self) -> str:
        """One line on a goal whose run is not a clean convergence (``kind``)."""
        if self.error:
            return self.error
        p = self.planner or PlannerRecord()
        parts = [f"**{self.kind}**", f"ended by {self.stop or 'n/a'}", f"e_p {_mm(self.final_position_error_m)} mm",
                 f"E^theta {_num(self.final_orientation_error, '.1e')}",
                 f"{p.failed}/{p.solves} solves failed"]
        if self.halving_s is not None and not self.converged:
            more = ""
            if self.final_position_error_m and self.final_position_error_m > POS_TOL_M:
                more = (f" (at that rate within {POS_TOL_M * 1e3:g} mm about "
                        f"{self.halving_s * math.log2(self.final_position_error_m / POS_TOL_M):.0f} s later)")
            parts.append(f"e_p halving every {self.halving_s:.0f} s over the last {CLOSING_WINDOW_S:.0f} s{more}")
        if self.contact_samples:
            parts.append(f"contact samples {self.contact_samples} (deepest {self.deepest_contact})")
        if self.violations:
            episodes = {k.split(".")[1]: v for k, v in (self.violations_detail or {}).items() if k.endswith(".episodes")}
            worst = {k.split(".")[1]: (k.split(".")[2], v) for k, v in (self.violations_detail or {}).items()
                     if k.split(".")[-1].startswith("worst")}
            parts.append("plant violations: " + ", ".join(
                f"{name} {n:g}" + (f" (worst {worst[name][1]:.3g} {worst[name][0][6:]} beyond its bound)" if name in worst else "")
                for name, n in episodes.items() if n))
        if self.active_at_end:
            parts.append(f"at the end: {', '.join(self.active_at_end)}")
        if p.failed:
            parts.append(f"last failure: {p.last_failure!r}")
        parts.append(f"last status: {p.last_status!r}")
        notable = [e for e in self.events if e.split(" ", 1)[0] in ("stuck", "unreachable", "goal_rejected", "gave_up")]
        if notable:
            parts.append(f"events: {'; '.join(notable[-2:])}")
        return ", ".join(parts)


def goal_sets(goal, variant: str) -> list[str]:
    """The ``--set`` items that give a run its goal (and its variant)."""
    sets = [f"nodes.planner.params.goal.p_world_m={json.dumps([float(v) for v in goal.p_world_m])}",
            f"nodes.planner.params.goal.zyx_rad={json.dumps([float(v) for v in goal.zyx_rad])}"]
    if variant != "paper":
        from mmpc.model.scenarios import scenario_file as table_file

        sets += [f"nodes.{n}.params.variant={variant}" for n in ("plant", "planner", "estimator")]
        sets.append(f"scenario_table={json.dumps(str(table_file(variant)))}")
    return sets


_NOTABLE = ("stuck", "slow", "unreachable", "goal_rejected", "gave_up", "converged", "recovery", "recovery_posture",
            "posture_done", "recovered", "recovery_ended")


def judge_log(g, mcap: Path, variant: str, *, stop: str = "", exit_code: int | None = None,
              wall_s: float | None = None, error: str | None = None, pos_tol_m: float = POS_TOL_M,
              ori_tol: float = ORI_TOL) -> GoalRun:
    """One goal's verdict from its run's log (against the goal; see the module doc)."""
    from mmpc.tools import report
    from mmpc.tools.scenarios import read_events

    gr = GoalRun(g.id, g.start_scenario, list(g.p_world_m), list(g.zyx_rad), str(mcap), stop, exit_code, wall_s,
                 error=error)
    if error is not None or not Path(mcap).is_file():
        gr.error = error or f"{mcap}: no log"
        return gr
    try:
        run = report.load_run(mcap)
        s = judge_against_goal(run, g.p_world_m, rot_zyx(*g.zyx_rad), pos_tol_m, ori_tol)
        gr.halving_s = closing(run.t_s, np.linalg.norm(run.p_world_ee - np.asarray(g.p_world_m, float), axis=1))
        gr.converged, gr.settling_time_s = s.converged, s.settling_time_s
        gr.final_position_error_m, gr.final_orientation_error = s.final_position_error_m, s.final_orientation_error
        gr.violations, gr.violations_detail = s.constraint_violations, _nonzero(s.violations_detail)
        gr.planner = planner_record(mcap)
        _, gr.contact_samples, gr.deepest_contact = path_contacts(mcap, variant)
        if not gr.converged:
            q_end = last_arm_q(mcap, variant)
            gr.active_at_end = [] if q_end is None else end_constraints(q_end, variant)
        events = read_events(Path(mcap))
        gr.events = [e for e in events if e.split(" ", 1)[0] in _NOTABLE]
        if not gr.stop:
            from mmpc.tools.scenarios import _stop_reason

            gr.stop = _stop_reason(events, exit_code)
    except Exception as exc:  # noqa: BLE001 - a cut log still gets a row
        gr.error = f"{mcap}: {exc}"
    return gr


def select_goals(goals: list, limit: int | None = None, only: list[int] | None = None) -> list:
    """The goals ``only`` names (by id, in the file's order), then the first ``limit`` of them."""
    if only:
        known = {g.id for g in goals}
        missing = [i for i in only if i not in known]
        if missing:
            raise ConfigError(f"--only {','.join(map(str, only))}: no goal with id {', '.join(map(str, missing))} in the set")
        goals = [g for g in goals if g.id in set(only)]
    return goals[:limit] if limit else goals


def run_goals(goal_set, out: Path, *, limit: int | None = None, only: list[int] | None = None, seed: int | None = None,
              time_limit_s: float = 180.0, extra_sets: Sequence[str] = (), pos_tol_m: float = POS_TOL_M,
              ori_tol: float = ORI_TOL, progress=None, from_logs: bool = False) -> list[GoalRun]:
    """Run the goals one after the other (``--jobs 1``: one stack at a time on a shared machine);
    ``from_logs``: run nothing, judge the logs an earlier run left in ``out`` (goal_<id>.mcap)."""
    from mmpc import config
    from mmpc.runtime.launch_file import load_launch_file
    from mmpc.runtime.processes import free_port
    from mmpc.tools.scenarios import RunRequest, _overrides, check_shared_settings, run_one, scenario_file

    goals = select_goals(goal_set.goals, limit, only)
    out.mkdir(parents=True, exist_ok=True)
    planned: list[tuple[Any, RunRequest, LaunchPlan | None, list[str]]] = []  # (goal, request, plan, sets)
    for g in goals:  # every run is validated before the first starts
        req = RunRequest(f"goal_{g.id}", scenario_file(g.start_scenario))
        extra = goal_sets(g, goal_set.variant) + list(extra_sets)
        if from_logs:
            if (out / f"{req.name}.mcap").is_file():
                planned.append((g, req, None, extra))
            continue
        sets = _overrides(req, out, mode="lockstep", seed=seed, time_limit_s=time_limit_s, wall_limit_s=None,
                          port=0, extra=extra)
        run_plan = load_launch_file(req.launch_file, overrides=config.parse_set(sets))
        check_shared_settings(run_plan)
        planned.append((g, req, run_plan, extra))
    say = (lambda text, end="\n": (progress.write(text + end), progress.flush())) if progress else (lambda *a, **k: None)
    earlier = {}  # from_logs: what the runs' own table said of the launcher (wall time, exit code)
    if from_logs and (out / "goals.json").is_file():
        earlier = {r["goal_id"]: r for r in json.loads((out / "goals.json").read_text()).get("runs", [])}
    results = []
    for k, (g, req, plan, extra) in enumerate(planned, 1):
        say(f"[{k}/{len(planned)}] goal {g.id} from scenario {g.start_scenario} ... ", end="")
        if from_logs:
            e = earlier.get(g.id, {})
            gr = judge_log(g, out / f"{req.name}.mcap", goal_set.variant, stop=e.get("stop", ""),
                           exit_code=e.get("exit_code"), wall_s=e.get("wall_s"), pos_tol_m=pos_tol_m, ori_tol=ori_tol)
        else:
            sets = _overrides(req, out, mode="lockstep", seed=seed, time_limit_s=time_limit_s, wall_limit_s=None,
                              port=free_port(), extra=extra)
            assert plan is not None  # planned with its plan unless from_logs
            (r,) = run_one(req, plan, sets, out, pos_tol_m, ori_tol)   # one robot a goal run
            gr = judge_log(g, Path(r.mcap), goal_set.variant, stop=r.stop, exit_code=r.exit_code, wall_s=r.wall_s,
                           error=r.error if r.summary is None else None, pos_tol_m=pos_tol_m, ori_tol=ori_tol)
        results.append(gr)
        say(("converged" if gr.converged else "NOT converged") + f" ({gr.stop}), e_p {_mm(gr.final_position_error_m)} mm, "
            f"E^theta {_num(gr.final_orientation_error, '.1e')}, violations {gr.violations}, contact samples "
            f"{gr.contact_samples}; {_num(gr.wall_s, '.0f')} s wall")
        _write_tables(out, results, goal_set)  # after every run: a stopped benchmark keeps what it measured
        if gr.stop == "interrupted":
            break
    _write_tables(out, results, goal_set)
    return results


def _write_tables(out: Path, results: list[GoalRun], goal_set) -> None:
    (out / "goals.md").write_text(table_text(results, goal_set))
    (out / "goals.json").write_text(json.dumps({"goal_file": str(goal_set.path), "variant": goal_set.variant,
                                                "converged": sum(r.converged for r in results),
                                                "outcomes": dict(Counter(r.kind for r in results)),
                                                "runs": [{**asdict(r), "kind": r.kind} for r in results]}, indent=2) + "\n")


def _nonzero(detail: dict | None) -> dict | None:
    return None if detail is None else {k: v for k, v in detail.items() if v}


# --------------------------------------------------------------------------- the table
def _num(x, spec: str, scale: float = 1.0) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return format(x * scale, spec)


def _mm(x) -> str:
    return _num(x, ".3f", 1e3)


def table_text(results: list[GoalRun], goal_set=None) -> str:
    """One row a goal, the rate, and one line per goal that did not converge."""
    head = ["goal", "start", "p_world_m", "zyx_rad", "converged", "settling s", "final e_p mm", "final E^theta",
            "violations", "contacts", "failed solves", "run ended", "outcome"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        p = r.planner
        lines.append("| " + " | ".join([
            str(r.goal_id), str(r.start_scenario), "[" + ", ".join(f"{v:.3f}" for v in r.p_world_m) + "]",
            "[" + ", ".join(f"{v:.2f}" for v in r.zyx_rad) + "]", "yes" if r.converged else "**no**",
            _num(r.settling_time_s, ".1f"), _mm(r.final_position_error_m), _num(r.final_orientation_error, ".1e"),
            "n/a" if r.violations is None else str(r.violations),
            "n/a" if r.contact_samples is None else (f"{r.contact_samples} ({r.deepest_contact})" if r.contact_samples
                                                     else "0"),
            "n/a" if p is None else f"{p.failed}/{p.solves}", r.stop, r.kind]) + " |")
    n, ok = len(results), sum(r.converged for r in results)
    clean = sum(r.converged and r.violations == 0 and r.contact_samples == 0 for r in results)
    touched = sum(bool(r.contact_samples) for r in results)
    src = f" of {goal_set.path}" if goal_set is not None and goal_set.path else ""
    lines += ["", f"{ok} of {n} goals{src} converged ({100.0 * ok / max(n, 1):.1f} %), {clean} of them with 0 "
              f"violations at the plant and no contact: the plant's true end-effector error within {POS_TOL_M * 1e3:g} mm "
              f"and E^theta {ORI_TOL:g} of the goal at the end of the run (judged against the goal, not Table 1). "
              f"Contacts: samples of the run (10 Hz, the plant's ground truth put into the exact shapes, "
              f"mmpc.tools.bench_goals.path_contacts) with two bodies overlapping; {touched} of {n} runs touched."]
    kinds = Counter(r.kind for r in results)
    lines.append("By outcome: " + ", ".join(f"{k} {kinds[k]}" for k in FAILURE_KINDS if kinds[k]) + " ("
                 + "; ".join(f"{k}: {FAILURE_KINDS[k]}" for k in FAILURE_KINDS if kinds[k] and k != "converged") + ").")
    for r in results:
        if r.kind != "converged":
            lines.append(f"- goal {r.goal_id} (from scenario {r.start_scenario}): {r.why()}")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, metavar="FILE.yaml", help="a goal set (python -m mmpc.tools.goals)")
    parser.add_argument("--limit", type=int, metavar="N", help="the first N goals only")
    parser.add_argument("--only", metavar="ID,ID", help="these goals only (their ids in the file)")
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time (only 1: the stacks share 2 cores)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"logs and tables (default {DEFAULT_OUT})")
    parser.add_argument("--seed", type=int, help="the runs' seed (default the launch files')")
    parser.add_argument("--time-limit-s", type=float, default=180.0, help="simulated time limit a run (default 180)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="extra launch override (repeatable)")
    parser.add_argument("--json", action="store_true", help="the results as JSON on stdout")
    parser.add_argument("--from-logs", action="store_true", help="run nothing: judge the logs already in --out")


def run(args: argparse.Namespace) -> int:
    from mmpc.tools.goals import GoalSet

    if args.jobs != 1:
        raise ConfigError(f"--jobs {args.jobs}: only 1 is supported (one stack at a time)")
    if args.limit is not None and args.limit < 1:
        raise ConfigError(f"--limit {args.limit}: expected >= 1")
    goal_set = GoalSet.load(args.file)
    t0 = time.monotonic()
    only = None
    if args.only:
        try:
            only = [int(v) for v in args.only.split(",") if v.strip()]
        except ValueError:
            raise ConfigError(f"--only {args.only}: expected goal ids separated by commas") from None
    results = run_goals(goal_set, args.out, limit=args.limit, only=only, seed=args.seed, time_limit_s=args.time_limit_s,
                        extra_sets=args.set, progress=sys.stderr if args.json else sys.stdout, from_logs=args.from_logs)
    if args.json:
        print((args.out / "goals.json").read_text(), end="")
    else:
        print()
        print(table_text(results, goal_set), end="")
        print(f"{time.monotonic() - t0:.0f} s wall; logs and tables (goals.md, goals.json) in {args.out}/")
    return 0 if results and all(r.converged for r in results) else 1
