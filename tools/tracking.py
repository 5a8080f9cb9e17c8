"""Tracking errors from a run's log (issue 17): the plant's ground truth against the trajectory in force.

    s = tracking_summary("runs/track_circle.mcap")      # None for a run without a trajectory
    s.rms_position_error_m, s.max_position_error_m, s.rms_orientation_error

What the log holds (the planner's, mmpc.planner.node): ``trajectory/active`` (nav_msgs/Path:
the trajectory tracked, sampled every 0.05 s, absolute stamps) and the ``trajectory_started``
event (``t0_ns=.. period_s=.. passes=.. preview=..``). The reference at each
``ground_truth/ee_pose`` stamp is the Path interpolated (linear in position, the geodesic in
orientation: at 0.05 s steps within 0.1 mm of the planner's cubic for the shipped files).
Judged: the samples after the first pass (t0 + period .. t0 + passes * period), so the start
from rest is left out; a single-pass trajectory is judged whole (``judged_from_s`` says so).
Errors: |p - p_r| (RMS and max, m) and E^theta = 3 - tr(R R_r^T) (eq. 16; RMS and max).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mmpc.model.metrics import orientation_error
from mmpc.model.trajectory import Trajectory
from mmpc.msgs import topics

__all__ = ["TrackingSummary", "TrackingErrors", "tracking_summary", "tracking_errors", "plot_tracking", "started_events",
           "markdown_rows", "markdown_table", "TABLE_HEAD"]

TOPIC_TRAJ = topics.topic("trajectory/active").ros_name
TOPIC_EE = topics.topic("ground_truth/ee_pose").ros_name
TOPIC_EVENTS = topics.topic("events").ros_name
TOPIC_STATS = topics.topic("solver_stats").ros_name
STARTED = "trajectory_started"


@dataclass(frozen=True)
class TrackingSummary:
    """The tracking errors of one run, on the plant's ground truth."""

    name: str
    preview: bool | None             # the planner's tracking.preview (None: not said)
    period_s: float
    passes: int
    judged_from_s: float             # from the trajectory's start (its t = 0)
    judged_s: float                  # how long a stretch was judged
    samples: int
    rms_position_error_m: float
    max_position_error_m: float
    rms_orientation_error: float     # sqrt(mean(E^theta^2)), E^theta = 3 - tr(R R_r^T), eq. (16)
    max_orientation_error: float
    solve_time_mean_s: float | None  # the planner's solves while the trajectory ran
    solve_time_max_s: float | None
    fallbacks: int | None            # of those solves, commands from a fallback
    watchdog_stops: int = 0          # the plant's `watchdog` events (no valid command in time: motors stopped)
    deadline_misses: int | None = None  # the planner's count at the end of the trajectory


def started_events(events: list[str]) -> list[dict[str, str]]:
    """The ``trajectory_started`` events' fields, in order."""
    out = []
    for e in events:
        word, _, detail = e.partition(" ")
        if word == STARTED:
            out.append(dict(kv.split("=", 1) for kv in detail.split() if "=" in kv))
    return out


@dataclass(frozen=True)
class TrackingErrors:
    """The series behind a :class:`TrackingSummary`: every ground-truth sample of the trajectory's span."""

    summary: TrackingSummary
    t_s: np.ndarray                 # from the trajectory's start
    position_error_m: np.ndarray
    orientation_error: np.ndarray   # E^theta, eq. (16)


def tracking_summary(path: str | Path, name: str | None = None, robot: str | None = None) -> TrackingSummary | None:
    """The errors of the last trajectory a run tracked, or None when it tracked none."""
    errors = tracking_errors(path, name, robot)
    return None if errors is None else errors.summary


def tracking_errors(path: str | Path, name: str | None = None, robot: str | None = None) -> TrackingErrors | None:
    """The errors over the last trajectory a run tracked, and their summary; None when it tracked none."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from mmpc.msgs.trajectory import poses_from_path
    from mmpc.msgs.convert import pose_from_msg
    from mmpc.tools.report import ReportError

    path = Path(path)
    ns = f"/{robot}" if robot else ""
    t_traj, t_ee, t_ev, t_st = (ns + t for t in (TOPIC_TRAJ, TOPIC_EE, TOPIC_EVENTS, TOPIC_STATS))
    path_msg, events, ee, stats = None, [], [], []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        try:
            for _, channel, _, msg in reader.iter_decoded_messages(topics=[t_traj, t_ee, t_ev, t_st]):
                if channel.topic == t_traj:
                    path_msg = msg if len(msg.poses) else None   # an empty Path: none in force
                elif channel.topic == t_ev:
                    events.append(msg.data)
                elif channel.topic == t_ee:
                    p, R = pose_from_msg(msg.pose)
                    ee.append((_ns(msg.header.stamp), p, R))
                elif channel.topic == t_st:
                    stats.append((_ns(msg.state_stamp), float(msg.solve_time_s), int(msg.fallback), int(msg.deadline_misses)))
        except Exception as exc:  # noqa: BLE001 - a cut or foreign file
            raise ReportError(f"{path}: cannot read the MCAP file ({exc}); try `mmpc recover {path}`") from None
    started = started_events(events)
    if path_msg is None or not started:
        return None
    info = started[-1]
    stamps, P, R = poses_from_path(path_msg, topic=t_traj)
    ref = Trajectory((stamps - stamps[0]) * 1e-9, P, R, interpolation="linear", source=t_traj)
    t0_ns = int(info.get("t0_ns", stamps[0]))
    period_s, passes = float(info.get("period_s", ref.duration_s)), int(info.get("passes", 1))
    start_s = period_s if passes > 1 else 0.0
    end_s = period_s * passes
    t_all, e_p_all, e_th_all = [], [], []
    for t_ns, p, Rm in ee:
        t = (t_ns - t0_ns) * 1e-9
        if 0.0 <= t <= end_s:
            p_r, R_r = ref.pose((t_ns - int(stamps[0])) * 1e-9)
            t_all.append(t)
            e_p_all.append(float(np.linalg.norm(p - p_r)))
            e_th_all.append(orientation_error(Rm, R_r))
    t_a = np.array(t_all)
    judged = t_a >= start_s
    if not judged.any():
        raise ReportError(f"{path}: no {t_ee} samples between {start_s:g} s and {end_s:g} s of the trajectory")
    e_p_a, e_th_a = np.array(e_p_all)[judged], np.array(e_th_all)[judged]
    solves = [(s, fb, dm) for t_ns, s, fb, dm in stats if t0_ns <= t_ns <= t0_ns + int(end_s * 1e9)]
    st = np.array([s for s, _, _ in solves], float)
    preview = info.get("preview")
    summary = TrackingSummary(
        name=name or (f"{path.stem} {robot}" if robot else path.stem),
        preview=None if preview is None else preview == "true", period_s=period_s, passes=passes,
        judged_from_s=start_s, judged_s=end_s - start_s, samples=int(judged.sum()),
        rms_position_error_m=float(np.sqrt(np.mean(e_p_a ** 2))), max_position_error_m=float(e_p_a.max()),
        rms_orientation_error=float(np.sqrt(np.mean(e_th_a ** 2))), max_orientation_error=float(e_th_a.max()),
        solve_time_mean_s=float(st.mean()) if st.size else None, solve_time_max_s=float(st.max()) if st.size else None,
        fallbacks=sum(1 for _, fb, _ in solves if fb != 0) if solves else None,
        watchdog_stops=sum(1 for e in events if e.startswith("watchdog ")),
        deadline_misses=solves[-1][2] if solves else None)
    return TrackingErrors(summary, t_a, np.array(e_p_all), np.array(e_th_all))


def _ns(t) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


TABLE_HEAD = ["run", "preview", "judged", "RMS e_p mm", "max e_p mm", "RMS E^theta", "max E^theta",
              "solve mean / max ms", "fallbacks", "deadline misses", "watchdog stops"]


def markdown_rows(rows: list[TrackingSummary]) -> list[str]:
    """The tracking table's rows (``TABLE_HEAD``), one a run."""
    out = []
    for s in rows:
        judged = (f"pass 2..{s.passes} ({s.judged_s:g} s)" if s.passes > 1 else f"whole ({s.judged_s:g} s)")
        solve = ("n/a" if s.solve_time_mean_s is None or s.solve_time_max_s is None  # both or neither
                 else f"{s.solve_time_mean_s * 1e3:.1f} / {s.solve_time_max_s * 1e3:.1f}")
        cells = [s.name, {True: "yes", False: "no", None: "?"}[s.preview], judged,
                 f"{s.rms_position_error_m * 1e3:.2f}", f"{s.max_position_error_m * 1e3:.2f}",
                 f"{s.rms_orientation_error:.2e}", f"{s.max_orientation_error:.2e}", solve,
                 "n/a" if s.fallbacks is None else str(s.fallbacks),
                 "n/a" if s.deadline_misses is None else str(s.deadline_misses), str(s.watchdog_stops)]
        out.append("| " + " | ".join(cells) + " |")
    return out


def markdown_table(rows: list[TrackingSummary]) -> str:
    lines = ["| " + " | ".join(TABLE_HEAD) + " |", "|" + "---|" * len(TABLE_HEAD)] + markdown_rows(rows)
    return "\n".join(lines) + "\n"


def plot_tracking(series: list[TrackingErrors], out: Path) -> Path:
    """``tracking_error.png``: |e_p| (mm) and E^theta over each trajectory's time, the judged part shaded."""
    import matplotlib.pyplot as plt

    from mmpc.tools.report import _colors, _save

    fig, (ax_p, ax_r) = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    for e, c in zip(series, _colors(len(series))):
        ax_p.plot(e.t_s, e.position_error_m * 1e3, color=c, lw=1.2, label=e.summary.name)
        ax_r.semilogy(e.t_s, np.maximum(e.orientation_error, 1e-12), color=c, lw=1.2)
        ax_p.axvspan(e.summary.judged_from_s, e.summary.judged_from_s + e.summary.judged_s, color=c, alpha=0.06)
    ax_p.set_ylabel("|p - r_p(t)| [mm]")
    ax_r.set_ylabel(r"$E^\theta$ against $R_r(t)$")
    ax_r.set_xlabel("time from the trajectory's start [s] (shaded: judged, after the first pass)")
    ax_p.set_title("tracking error: the plant's ground truth against trajectory/active")
    for ax in (ax_p, ax_r):
        ax.grid(True, alpha=0.3)
    ax_p.legend(fontsize=8, ncols=2)
    return _save(fig, out / "tracking_error.png")
