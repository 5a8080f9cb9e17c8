"""``mmpc report FILE... [--out DIR]``: the paper's figures and a summary table from MCAP logs.

Figures (PNG, every run overlaid, one colour a run):

- ``ee_path.png`` (Fig. 3): the end-effector's path from ``ground_truth/ee_pose``, its three
  projections (x-y, x-z, y-z) on top and the 3D path below; start o, reference *.
- ``position_error.png`` (Fig. 4): |p_world_ee - p_ref| over time, m.
- ``orientation_error.png`` (Fig. 5): E^theta = 3 - tr(R R_r^T) over time, eq. (16).
- ``solve_time.png``: the planner's solve time per period over time, and its histogram.

Table (``summary.md`` and ``summary.json``), one row a run:

- converged / settling time: the run has converged when its last ground-truth sample is
  within both tolerances (``--pos-tol-m``, default 1 mm; ``--ori-tol``, E^theta, default
  1e-5: the thresholds the project reads in the paper); the settling time is the first time
  after which every sample stays within both (the paper does not define it). The planner's
  own ``SolverStats.converged`` flag of the last solve (judged on its estimated state) is
  shown beside it; where the planner said it could not get there (its progress supervision,
  ``mmpc.planner.progress``, on ``events``) that column says so: ``unreachable`` after a
  ``gave_up`` event, ``stuck`` after a ``stuck`` event that no ``recovered`` or ``converged``
  followed (``planner_outcome`` and its event's text in the JSON);
- final position / orientation errors: at the last ``ground_truth/ee_pose`` sample, against the
  reference in force when it arrived;
- solve time mean / max / std (population std, ddof = 0) over every ``solver_stats`` sample of
  a solve (not the periods in which the planner, having given up, held the robot at rest without
  solving: status ``HELD_STATUS``);
  deadline misses (the largest of the cumulative ``deadline_misses``), fallbacks (solves whose
  command came from a fallback);
- constraint violations seen at the plant: the plant's own count, from its last
  ``<plant>: constraints`` status on ``diagnostics`` (``mmpc.plant.monitor``: checked every
  physics step on the true state): the number of episodes (separate entries into violation)
  summed over its constraints (joint positions and speeds, wheel speeds, end-effector box,
  manipulability, contacts), the per-constraint values in the JSON. Contacts (``contact``: two
  bodies overlapping deeper than the plant's tolerance, an episode per pair entering contact)
  are also shown apart in the column, ``5 (3 contact)``, and the JSON lists each pair that was
  in contact with its worst depth (``contacts_worst_mm``, e.g. ``"base_link/wam_link3": 98.7``). A log without that status falls back
  to ``joint_states`` samples in which some joint is beyond its URDF position limits or
  ``velocity`` limit by more than ``LIMIT_TOL`` (URDF from the file: ``mmpc.urdf`` metadata,
  else the ``robot_description`` topic); the JSON's ``violations_source`` says which.
- messages lost: the logger's final ``mmpc.loss`` count (sequence gaps per publisher); for a
  recovered file without a final count, the last periodic one, marked as partial.

The reference: the goal the planner pursued, from its latched ``goal/active`` samples (its
first goal, whatever the launch file gave it, then each ``reference`` it accepted; the one in
force when each ground-truth sample arrived); a log without any (older logs) falls back to the
``reference`` samples, then to the launch scenario's ``reference_pose_zyx`` recorded in
``mmpc.run``, with R = Rz(a) Ry(b) Rx(c).

Several goals in a run: each ``goal/active`` sample starts a goal, judged on its own
(``RunSummary.goals``, one :class:`GoalSummary` each: converged when the last ground-truth
sample before the next goal is within both tolerances, settling time from the goal's start,
final errors at that sample, the planner's outcome from the events between its ``goal`` event
and the next). The run's own ``converged``, settling time and final errors are those of the
goal in force at the end; a goal replaced before it converged is ``superseded``.

Several robots in one file (a logger's ``robots``: topics ``/<robot>/<name>``): one run a robot,
named ``<file> <robot>``, each from its own topics (``robots_in``, ``load_run(..., robot=)``).

Times are the messages' header stamps (simulation time), from the first ground-truth sample.
The file is decoded with its own embedded schemas (``mcap_ros2``), so old logs stay readable.
"""
from __future__ import annotations

import argparse
import json
import math
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mmpc.errors import MmpcError
from mmpc.logger.recorder import META_LOSS, META_RUN, META_URDF
from mmpc.model.metrics import (ORIENTATION_THRESHOLD, POSITION_THRESHOLD_M, orientation_error, settling_time_s,
                                within_thresholds)
from mmpc.model.pose import rot_zyx
from mmpc.msgs import topics
from mmpc.msgs.convert import pose_from_msg
from mmpc.planner.progress import HELD_STATUS  # light: not the NMPC

TOPIC_EE = topics.topic("ground_truth/ee_pose").ros_name
TOPIC_REF = topics.topic("reference").ros_name
TOPIC_GOAL = topics.topic("goal/active").ros_name
TOPIC_STATS = topics.topic("solver_stats").ros_name
TOPIC_JOINTS = topics.topic("joint_states").ros_name
TOPIC_URDF = topics.topic("robot_description").ros_name
TOPIC_DIAG = topics.topic("diagnostics").ros_name
TOPIC_EVENTS = topics.topic("events").ros_name
PLANT_CONSTRAINTS_STATUS = ": constraints"  # status name suffix of mmpc.plant.node's constraint report

POS_TOL_M = POSITION_THRESHOLD_M  # the paper's convergence thresholds (mmpc.model.metrics), on the plant's ground truth
ORI_TOL = ORIENTATION_THRESHOLD  # E^theta, eq. (16)
LIMIT_TOL = 1e-3  # rad (position) and rad/s (speed) beyond a URDF limit before it counts


class ReportError(MmpcError, ValueError):
    """A log cannot be turned into a report (names the file and what is missing)."""


@dataclass(frozen=True)
class JointLimits:
    lower: float  # rad (-inf when the joint has none, e.g. continuous)
    upper: float
    velocity: float  # rad/s (inf when none)


def joint_limits_from_urdf(text: str) -> dict[str, JointLimits]:
    """Every joint's position and speed limits from a URDF's ``<limit>`` tags."""
    limits = {}
    for joint in ET.fromstring(text).iter("joint"):
        lim = joint.find("limit")
        if lim is None:
            continue
        bounded = joint.get("type") in ("revolute", "prismatic")
        vel = lim.get("velocity")
        limits[joint.get("name", "")] = JointLimits(
            float(lim.get("lower", "0")) if bounded else -math.inf,
            float(lim.get("upper", "0")) if bounded else math.inf,
            float(vel) if vel not in (None, "") and float(vel) > 0 else math.inf,
        )
    return limits


def _stamp_s(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


@dataclass(frozen=True)
class Violations:
    source: str  # "plant diagnostics" | "joint_states vs URDF"
    count: int  # plant: episodes summed over constraints; fallback: violating samples
    detail: dict[str, float]
    contacts_worst_mm: dict[str, float] = field(default_factory=dict)  # "a/b" -> worst depth, mm (plant only)

    @property
    def contact_episodes(self) -> int | None:
        """Contact episodes in ``count`` (None: the plant did not check contacts)."""
        v = self.detail.get("violation.contact.episodes")
        return None if v is None else int(v)


def plant_violations(values: dict[str, str]) -> Violations:
    """The plant's cumulative ``violation.<name>.<what>`` values and its ``"a/b"`` contact
    pairs (worst depth, mm), from one constraints status."""
    detail: dict[str, float] = {}
    contacts: dict[str, float] = {}
    for k, v in values.items():
        if k.startswith("violation.") or "/" in k:
            try:
                (detail if k.startswith("violation.") else contacts)[k] = float(v)
            except ValueError:
                continue
    episodes = sum(v for k, v in detail.items() if k.endswith(".episodes"))
    return Violations("plant diagnostics", int(episodes), detail, contacts)


def violations_cell(count: int | None, source: str | None, contact_episodes: int | None) -> str:
    """The ``violations`` column of every table: the count, its contacts apart when there are
    any (``5 (3 contact)``), ``*`` when counted from joint_states instead of the plant."""
    if count is None:
        return "n/a"
    text = str(count) + ("*" if source == "joint_states vs URDF" else "")
    return text + (f" ({contact_episodes} contact)" if contact_episodes else "")


@dataclass
class RunLog:
    """One run's series, as read from its file (arrays with units in their names)."""

    name: str
    path: Path
    t_s: np.ndarray  # ground-truth sample times from the first one, s
    p_world_ee: np.ndarray  # (N, 3) m
    R_world_ee: np.ndarray  # (N, 3, 3)
    p_ref: np.ndarray  # (N, 3) the reference in force at each sample (NaN before the first)
    R_ref: np.ndarray  # (N, 3, 3)
    t_stats_s: np.ndarray  # solver_stats stamps from the same origin, s
    solve_time_s: np.ndarray
    deadline_misses: np.ndarray
    fallback: np.ndarray
    planner_converged: np.ndarray
    violations: Violations | None  # None: neither plant diagnostics nor joint states + URDF
    lost: int | None
    lost_partial: bool
    run_metadata: dict[str, str] = field(default_factory=dict)
    reference_source: str = "reference topic"
    events: list[str] = field(default_factory=list)  # the `events` strings, in arrival order
    goal_index: np.ndarray | None = None  # (N,) which goal (0, 1, ..) was in force at each sample, -1 before any

    @property
    def position_error_m(self) -> np.ndarray:
        return np.linalg.norm(self.p_world_ee - self.p_ref, axis=1)

    @property
    def orientation_error(self) -> np.ndarray:
        """E^theta per sample, eq. (16)."""
        return np.array([orientation_error(R, Rr) if np.isfinite(Rr).all() else np.nan
                         for R, Rr in zip(self.R_world_ee, self.R_ref)])


def robots_in(path: str | Path) -> list[str]:
    """The robots a file holds apart (a logger's ``robots``: topics ``/<robot>/<name>``); [] for one."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        try:
            for m in make_reader(f).iter_metadata():
                if m.name == META_RUN and m.metadata.get("robots"):
                    return [r for r in m.metadata["robots"].split(",") if r]
        except Exception:  # noqa: BLE001 - load_run says what is wrong with the file
            return []
    return []


def robots_or_one(path: str | Path) -> list[str | None]:
    """``robots_in(path)``, or ``[None]`` for a file of one robot (what ``load_run(..., robot=)`` takes)."""
    robots: list[str | None] = list(robots_in(path))
    return robots or [None]


def load_run(path: str | Path, name: str | None = None, robot: str | None = None) -> RunLog:
    """Read what the report needs from one MCAP file (``robot``: that robot's topics of a file of several)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    if not path.is_file():
        raise ReportError(f"{path}: no such file")
    ee_t, ee_p, ee_R, ref_p, ref_R, ee_goal = [], [], [], [], [], []
    st_t, st_solve, st_miss, st_fb, st_conv = [], [], [], [], []
    events: list[str] = []
    joints: list = []
    urdf_from_topic = ""
    ref: tuple[np.ndarray, np.ndarray] | None = None
    goal: tuple[np.ndarray, np.ndarray] | None = None  # the latest goal/active sample
    n_goals = 0
    goal_idx: list[int] = []
    ref_seen = False
    nan_p, nan_R = np.full(3, np.nan), np.full((3, 3), np.nan)
    plant_status: dict[str, str] | None = None  # the last constraints status of the plant
    ns = f"/{robot}" if robot else ""
    T_EE, T_REF, T_GOAL, T_STATS, T_JOINTS, T_URDF, T_DIAG, T_EVENTS = (
        ns + t for t in (TOPIC_EE, TOPIC_REF, TOPIC_GOAL, TOPIC_STATS, TOPIC_JOINTS, TOPIC_URDF, TOPIC_DIAG, TOPIC_EVENTS))
    wanted = [T_EE, T_REF, T_GOAL, T_STATS, T_JOINTS, T_URDF, T_DIAG, T_EVENTS]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        try:
            meta: dict[str, list[dict[str, str]]] = {}
            for m in reader.iter_metadata():
                meta.setdefault(m.name, []).append(dict(m.metadata))
            messages = list(reader.iter_decoded_messages(topics=wanted))
        except Exception as exc:  # noqa: BLE001 - a cut or foreign file
            raise ReportError(f"{path}: cannot read the MCAP file ({exc}); try `mmpc recover {path}`") from None
    for _, channel, _, msg in messages:  # in log-time (arrival) order
        if channel.topic == T_REF:
            ref, ref_seen = pose_from_msg(msg.pose), True
        elif channel.topic == T_GOAL:
            new = pose_from_msg(msg.pose)
            if goal is None or not (np.allclose(new[0], goal[0], atol=1e-12) and np.allclose(new[1], goal[1], atol=1e-12)):
                n_goals += 1  # the same pose again (a restarted planner's announcement) is no new goal
            goal = new
        elif channel.topic == T_EE:
            p, R = pose_from_msg(msg.pose)
            ee_t.append(_stamp_s(msg.header))
            ee_p.append(p)
            ee_R.append(R)
            ref_p.append(ref[0] if ref else nan_p)
            ref_R.append(ref[1] if ref else nan_R)
            ee_goal.append(goal)
            goal_idx.append(n_goals - 1)
        elif channel.topic == T_EVENTS:
            events.append(msg.data)
        elif channel.topic == T_STATS:
            if msg.status == HELD_STATUS:  # no solve: held at rest after giving up
                continue
            st_t.append(_stamp_s(msg.header))
            st_solve.append(msg.solve_time_s)
            st_miss.append(msg.deadline_misses)
            st_fb.append(msg.fallback)
            st_conv.append(msg.converged)
        elif channel.topic == T_JOINTS:
            joints.append(msg)
        elif channel.topic == T_URDF and not urdf_from_topic:
            urdf_from_topic = msg.data
        elif channel.topic == T_DIAG:
            for st in msg.status:
                if st.name.endswith(PLANT_CONSTRAINTS_STATUS) and any(kv.key.startswith("violation.") for kv in st.values):
                    plant_status = {kv.key: kv.value for kv in st.values}
    if not ee_t:
        raise ReportError(f"{path}: no {T_EE} samples: the report needs the plant's ground truth")
    run_meta = (meta.get(META_RUN) or [{}])[0]
    reference_source = "reference topic"
    goal_index = None
    if n_goals:  # what the planner pursued, as it said on goal/active
        reference_source = "goal/active"
        first = next((g for g in ee_goal if g is not None), goal)
        assert first is not None  # n_goals > 0: a goal/active sample was read
        ref_p = [(g or first)[0] for g in ee_goal]  # samples before the first goal/active: the first goal's
        ref_R = [(g or first)[1] for g in ee_goal]
        goal_index = np.maximum(np.array(goal_idx, dtype=int), 0)
    elif not ref_seen:  # no reference sample at all: the launch scenario's (the planner's first goal)
        scenario_ref = _scenario_reference(run_meta)
        if scenario_ref is None:
            raise ReportError(f"{path}: no {TOPIC_REF} samples and no scenario reference_pose_zyx in {META_RUN}")
        ref_p = [scenario_ref[0]] * len(ee_t)
        ref_R = [scenario_ref[1]] * len(ee_t)
        reference_source = "launch scenario"
    t0 = ee_t[0]
    urdf = (meta.get(META_URDF) or [{}])[0].get("text", "") or urdf_from_topic
    losses = meta.get(META_LOSS) or []
    final = [m for m in losses if m.get("final") == "true"]
    loss = (final or losses)[-1] if losses else None
    if plant_status is not None:
        violations = plant_violations(plant_status)
    elif urdf and joints:
        counts = count_violations(joints, joint_limits_from_urdf(urdf))
        violations = Violations("joint_states vs URDF", counts.pop("samples"), {k: float(v) for k, v in counts.items()})
    else:
        violations = None
    return RunLog(
        name=name or ((f"{path.stem} {robot}" if robot else None) or run_meta.get("scenario") or path.stem), path=path,
        t_s=np.array(ee_t) - t0, p_world_ee=np.array(ee_p), R_world_ee=np.array(ee_R),
        p_ref=np.array(ref_p), R_ref=np.array(ref_R),
        t_stats_s=np.array(st_t) - t0, solve_time_s=np.array(st_solve, dtype=float),
        deadline_misses=np.array(st_miss, dtype=int), fallback=np.array(st_fb, dtype=int),
        planner_converged=np.array(st_conv, dtype=bool),
        violations=violations,
        lost=int(loss["lost"]) if loss else None, lost_partial=bool(loss) and not final,
        run_metadata=run_meta, reference_source=reference_source, events=events, goal_index=goal_index,
    )


def events_per_goal(events: list[str], n_goals: int) -> list[list[str]]:
    """The events of each of ``n_goals`` goals: split at the planner's ``goal`` events (the first
    goal's also gets what came before; a log whose first goal was not announced, the prefix)."""
    chunks: list[list[str]] = [[]]
    last_goal = None
    for text in events:
        word, _, detail = text.partition(" ")
        if word == "goal" and detail != last_goal:  # the same goal announced again (a restart) goes on
            chunks.append([])
            last_goal = detail
        chunks[-1].append(text)
    prefix, announced = chunks[0], chunks[1:]
    if len(announced) == n_goals and announced:
        announced[0] = prefix + announced[0]
        return announced
    out = [prefix] + announced  # the first goal not announced (older logs)
    out = out[-n_goals:] if len(out) >= n_goals else [[]] * (n_goals - len(out)) + out
    return out


def planner_outcome(events: list[str]) -> tuple[str | None, str]:
    """What the planner's progress supervision last said of the goal in force at the end of a run:
    ``("unreachable", detail)`` after ``gave_up``, ``("stuck", detail)`` after a ``stuck`` that no
    ``recovered`` or ``converged`` followed, else ``(None, "")``. A new ``goal`` starts afresh."""
    outcome: tuple[str | None, str] = (None, "")
    for text in events:
        word, _, detail = text.partition(" ")
        if word in ("goal", "recovered", "converged"):
            outcome = (None, "")
        elif word == "stuck":
            outcome = ("stuck", detail)
        elif word == "gave_up":
            outcome = ("unreachable", detail)
    return outcome


def _scenario_reference(run_meta: dict[str, str]) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        pose = [float(v) for v in json.loads(run_meta.get("scenario_json") or "{}")["reference_pose_zyx"]]
    except (KeyError, TypeError, ValueError):
        return None
    if len(pose) != 6:
        return None
    return np.array(pose[:3]), rot_zyx(*pose[3:])


def count_violations(joint_states: list, limits: dict[str, JointLimits], tol: float = LIMIT_TOL) -> dict[str, int]:
    """Samples with some joint beyond its URDF position or speed limit (by more than ``tol``)."""
    samples = position = speed = 0
    for js in joint_states:
        pos_bad = vel_bad = False
        vel = list(js.velocity)
        for i, (name, q) in enumerate(zip(js.name, js.position)):
            lim = limits.get(name)
            if lim is None:
                continue
            pos_bad |= q < lim.lower - tol or q > lim.upper + tol
            if i < len(vel):
                vel_bad |= abs(vel[i]) > lim.velocity + tol
        samples += pos_bad or vel_bad
        position += pos_bad
        speed += vel_bad
    return {"samples": samples, "position": position, "speed": speed}


# --------------------------------------------------------------------------- summary
@dataclass(frozen=True)
class GoalSummary:
    """One goal of a run, judged on the ground-truth samples while it was in force."""

    index: int                      # 0, 1, .. in the order the planner took them
    start_s: float                  # when it came into force (run time of its first sample; 0 for the first)
    p_world_m: list[float]          # the goal, odom
    zyx_rad: list[float]            # Table 1's angles of its orientation
    duration_s: float               # how long it was in force (to its last sample)
    converged: bool                 # its last sample within both tolerances
    settling_time_s: float | None   # from start_s
    final_position_error_m: float
    final_orientation_error: float
    superseded: bool                # another goal followed
    planner_outcome: str | None = None
    planner_outcome_detail: str = ""

    @property
    def outcome(self) -> str:
        """yes, or what the planner said (unreachable, stuck), superseded, else no."""
        if self.converged:
            return "yes"
        return self.planner_outcome or ("superseded" if self.superseded else "no")


@dataclass(frozen=True)
class RunSummary:
    name: str
    file: str
    duration_s: float
    converged: bool
    settling_time_s: float | None
    final_position_error_m: float
    final_orientation_error: float
    planner_converged: bool | None
    solves: int
    solve_time_mean_s: float | None
    solve_time_max_s: float | None
    solve_time_std_s: float | None
    deadline_misses: int | None
    fallbacks: int | None
    constraint_violations: int | None
    violations_source: str | None
    violations_detail: dict[str, float] | None
    contact_episodes: int | None  # of constraint_violations; None: contacts not checked
    contacts_worst_mm: dict[str, float] | None  # "a/b" -> worst depth (mm) of each pair that was in contact
    messages_lost: int | None
    messages_lost_partial: bool
    reference_source: str
    planner_outcome: str | None = None   # "unreachable" | "stuck" | None (planner_outcome())
    planner_outcome_detail: str = ""     # the text of that event
    goals: list[dict] = field(default_factory=list)  # one GoalSummary (as a dict) a goal pursued


def summarize_goals(run: RunLog, pos_tol_m: float = POS_TOL_M, ori_tol: float = ORI_TOL) -> list[GoalSummary]:
    """Each goal of the run on its own samples (one goal: the whole run)."""
    from mmpc.model.pose import zyx_from_rot

    e_p, e_th = run.position_error_m, run.orientation_error
    within = within_thresholds(e_p, e_th, pos_tol_m, ori_tol)
    idx = run.goal_index if run.goal_index is not None else np.zeros(len(run.t_s), dtype=int)
    present = sorted(set(int(i) for i in idx))
    per_events = events_per_goal(run.events, (max(present) + 1) if present else 1)
    out = []
    for k in present:
        sel = np.flatnonzero(idx == k)
        start = 0.0 if k == present[0] else float(run.t_s[sel[0]])
        t_settle = settling_time_s(run.t_s[sel], within[sel])
        outcome, detail = planner_outcome(per_events[k]) if k < len(per_events) else (None, "")
        last = sel[-1]
        out.append(GoalSummary(
            index=k, start_s=start, p_world_m=[float(v) for v in run.p_ref[last]],
            zyx_rad=[float(v) for v in zyx_from_rot(run.R_ref[last])] if np.isfinite(run.R_ref[last]).all() else [],
            duration_s=float(run.t_s[last] - start), converged=t_settle is not None,
            settling_time_s=None if t_settle is None else max(t_settle - start, 0.0),
            final_position_error_m=float(e_p[last]), final_orientation_error=float(e_th[last]),
            superseded=k != present[-1], planner_outcome=outcome, planner_outcome_detail=detail))
    return out


def summarize(run: RunLog, pos_tol_m: float = POS_TOL_M, ori_tol: float = ORI_TOL) -> RunSummary:
    goals = summarize_goals(run, pos_tol_m, ori_tol)
    last = goals[-1]  # the run's figures: the goal in force at the end
    solve = run.solve_time_s
    v = run.violations
    return RunSummary(
        name=run.name, file=str(run.path), duration_s=float(run.t_s[-1]),
        converged=last.converged, settling_time_s=last.settling_time_s,
        final_position_error_m=last.final_position_error_m, final_orientation_error=last.final_orientation_error,
        planner_converged=bool(run.planner_converged[-1]) if len(run.planner_converged) else None,
        solves=int(len(solve)),
        solve_time_mean_s=float(solve.mean()) if len(solve) else None,
        solve_time_max_s=float(solve.max()) if len(solve) else None,
        solve_time_std_s=float(solve.std()) if len(solve) else None,
        deadline_misses=int(run.deadline_misses.max()) if len(solve) else None,
        fallbacks=int(np.count_nonzero(run.fallback)) if len(solve) else None,
        constraint_violations=v.count if v else None, violations_source=v.source if v else None,
        violations_detail=dict(v.detail) if v else None,
        contact_episodes=v.contact_episodes if v else None,
        contacts_worst_mm=dict(v.contacts_worst_mm) if v else None,
        messages_lost=run.lost, messages_lost_partial=run.lost_partial, reference_source=run.reference_source,
        planner_outcome=last.planner_outcome, planner_outcome_detail=last.planner_outcome_detail,
        goals=[{**asdict(g), "outcome": g.outcome} for g in goals],
    )


def _fmt(x, spec: str = "", scale: float = 1.0) -> str:
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return format(x * scale, spec) if spec else str(x)


def markdown_table(rows: list[RunSummary], pos_tol_m: float, ori_tol: float) -> str:
    head = ["run", "converged", "settling s", "final e_p m", "final E^theta", "planner conv.",
            "solve mean ms", "solve max ms", "solve std ms", "deadline misses", "fallbacks",
            "violations", "lost"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lost = _fmt(r.messages_lost) + (" (partial)" if r.messages_lost_partial else "")
        cells = [r.name, _fmt(r.converged), _fmt(r.settling_time_s, ".2f"), _fmt(r.final_position_error_m, ".2e"),
                 _fmt(r.final_orientation_error, ".2e"), r.planner_outcome or _fmt(r.planner_converged),
                 _fmt(r.solve_time_mean_s, ".1f", 1e3), _fmt(r.solve_time_max_s, ".1f", 1e3),
                 _fmt(r.solve_time_std_s, ".1f", 1e3), _fmt(r.deadline_misses), _fmt(r.fallbacks),
                 violations_cell(r.constraint_violations, r.violations_source, r.contact_episodes), lost]
        lines.append("| " + " | ".join(cells) + " |")
        if len(r.goals) > 1:  # then one row a goal, each judged on its own samples
            for g in r.goals:
                gcells = [f"{r.name} goal {g['index']} (from {g['start_s']:.1f} s)", _fmt(g["converged"]),
                          _fmt(g["settling_time_s"], ".2f"), _fmt(g["final_position_error_m"], ".2e"),
                          _fmt(g["final_orientation_error"], ".2e"), g["outcome"]] + [""] * (len(head) - 6)
                lines.append("| " + " | ".join(gcells) + " |")
    lines += ["", "A run with several goals: its row is the goal in force at the end (settling from that goal's "
              "start), one row a goal beneath it. ",
              f"Converged: within |e_p| < {pos_tol_m} m and E^theta < {ori_tol} at the end; settling: "
              "the first time after which every sample stays within both. Violations: the plant's count of "
              "entries into violation of a constraint, contacts included and shown apart (from its diagnostics; "
              f"marked * when taken instead from joint_states beyond a URDF limit by more than {LIMIT_TOL}: "
              "violating samples). "
              "Lost: sequence gaps seen by the logger."]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- figures
def _colors(n: int):
    import matplotlib.pyplot as plt

    cmap = plt.get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def plot_paths(runs: list[RunLog], out: Path) -> Path:
    """Fig. 3: three projections on top, the 3D path below."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(12, 10), constrained_layout=True)
    grid = fig.add_gridspec(2, 3, height_ratios=[1, 1.6])
    views = [("x", "y", 0, 1), ("x", "z", 0, 2), ("y", "z", 1, 2)]
    axes = [fig.add_subplot(grid[0, i]) for i in range(3)]
    ax3 = fig.add_subplot(grid[1, :], projection="3d")
    for run, c in zip(runs, _colors(len(runs))):
        p = run.p_world_ee
        ref = run.p_ref[np.isfinite(run.p_ref).all(axis=1)]
        for ax, (a, b, i, j) in zip(axes, views):
            ax.plot(p[:, i], p[:, j], color=c, lw=1.4, label=run.name)
            ax.plot(p[0, i], p[0, j], "o", color=c, ms=6)
            if len(ref):
                ax.plot(ref[-1, i], ref[-1, j], "*", color=c, ms=12, mec="k", mew=0.5)
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=c, lw=1.4, label=run.name)
        ax3.scatter(*p[0], color=c, marker="o", s=30)
        if len(ref):
            ax3.scatter(*ref[-1], color=c, marker="*", s=150, edgecolors="k", linewidths=0.5)
    pts = np.concatenate([r.p_world_ee for r in runs] + [r.p_ref[np.isfinite(r.p_ref).all(axis=1)] for r in runs])
    centre = (pts.max(axis=0) + pts.min(axis=0)) / 2
    half = max(float((pts.max(axis=0) - pts.min(axis=0)).max()) / 2 * 1.1, 0.05)  # one scale for every view
    for ax, (a, b, i, j) in zip(axes, views):
        ax.set_xlim(centre[i] - half, centre[i] + half)
        ax.set_ylim(centre[j] - half, centre[j] + half)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(f"{a} [m]")
        ax.set_ylabel(f"{b} [m]")
        ax.set_title(f"{a}-{b} projection")
        ax.grid(True, alpha=0.3)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title("end-effector path (o start, * reference)")
    ax3.set_xlim(centre[0] - half, centre[0] + half)
    ax3.set_ylim(centre[1] - half, centre[1] + half)
    ax3.set_zlim(centre[2] - half, centre[2] + half)
    ax3.set_box_aspect((1, 1, 1))  # true proportions
    ax3.legend(loc="upper left", fontsize=8, ncols=2)
    return _save(fig, out / "ee_path.png")


def _plot_over_time(runs: list[RunLog], series, ylabel: str, title: str, out: Path, log: bool = False) -> Path:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.5), constrained_layout=True)
    for run, c in zip(runs, _colors(len(runs))):
        ax.plot(run.t_s, series(run), color=c, lw=1.4, label=run.name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if log:
        ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, ncols=2)
    return _save(fig, out)


def plot_solve_times(runs: list[RunLog], out: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, (ax_t, ax_h) = plt.subplots(2, 1, figsize=(9, 7), constrained_layout=True)
    all_ms = np.concatenate([r.solve_time_s for r in runs]) * 1e3 if runs else np.array([])
    bins = np.linspace(0.0, max(float(all_ms.max()) if all_ms.size else 1.0, 1e-3) * 1.05, 40)
    for run, c in zip(runs, _colors(len(runs))):
        ms = run.solve_time_s * 1e3
        ax_t.plot(run.t_stats_s, ms, ".-", color=c, lw=0.8, ms=3, label=run.name)
        ax_h.hist(ms, bins=bins, histtype="step", color=c, lw=1.4, label=run.name)
    if all_ms.size:
        ax_h.axvline(all_ms.mean(), color="k", ls="--", lw=1, label=f"mean {all_ms.mean():.1f} ms")
    ax_t.set_xlabel("time [s]")
    ax_t.set_ylabel("solve time [ms]")
    ax_t.set_title("OCP solve time per control period")
    ax_h.set_xlabel("solve time [ms]")
    ax_h.set_ylabel("solves")
    ax_h.set_title("solve time histogram")
    for ax in (ax_t, ax_h):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, ncols=2)
    return _save(fig, out / "solve_time.png")


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _json_safe(x):
    """NaN (no reference yet, no samples) as JSON null: strict JSON has no NaN."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_json_safe(v) for v in x]
    return x


def write_report(paths: list[Path], out: Path, pos_tol_m: float = POS_TOL_M, ori_tol: float = ORI_TOL) -> list[Path]:
    """Figures and tables for ``paths`` into ``out``; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    out.mkdir(parents=True, exist_ok=True)
    runs = [load_run(p, robot=r) for p in paths for r in robots_or_one(p)]  # several robots: one run each
    rows = [summarize(r, pos_tol_m, ori_tol) for r in runs]
    written = [
        plot_paths(runs, out),
        _plot_over_time(runs, lambda r: r.position_error_m, "position error [m]",
                        "end-effector position error |p - p_ref|", out / "position_error.png"),
        _plot_over_time(runs, lambda r: r.orientation_error, r"$E^\theta = 3 - \mathrm{tr}(R R_r^\top)$",
                        "end-effector orientation error, eq. (16)", out / "orientation_error.png"),
        plot_solve_times(runs, out),
    ]
    from mmpc.tools import tracking  # issue 17: the runs that tracked a trajectory, their tracking errors

    series = [e for e in (tracking.tracking_errors(r.path, name=r.name, robot=r.name.split(" ")[-1] if robots_in(r.path)
                                                   else None) for r in runs) if e is not None]
    tracked = [e.summary for e in series]
    if series:
        written.append(tracking.plot_tracking(series, out))
    md, js = out / "summary.md", out / "summary.json"
    md.write_text(markdown_table(rows, pos_tol_m, ori_tol)
                  + (f"\nTrajectory tracking ({tracking.__name__}: ground truth against trajectory/active, after the "
                     f"first pass):\n\n{tracking.markdown_table(tracked)}" if tracked else ""))
    js.write_text(json.dumps({"pos_tol_m": pos_tol_m, "ori_tol": ori_tol, "limit_tol": LIMIT_TOL,
                              "runs": [_json_safe(asdict(r)) for r in rows],
                              "tracking": [_json_safe(asdict(s)) for s in tracked]}, indent=2) + "\n")
    return written + [md, js]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", type=Path, help="MCAP logs (one run each; overlaid)")
    parser.add_argument("--out", type=Path, default=Path("report"), help="output folder (default: ./report)")
    parser.add_argument("--pos-tol-m", type=float, default=POS_TOL_M, help="convergence tolerance on |e_p|, m")
    parser.add_argument("--ori-tol", type=float, default=ORI_TOL, help="convergence tolerance on E^theta")


def run(args: argparse.Namespace) -> int:
    written = write_report(args.files, args.out, args.pos_tol_m, args.ori_tol)
    print((args.out / "summary.md").read_text(), end="")
    print("wrote " + ", ".join(str(p) for p in written))
    return 0
