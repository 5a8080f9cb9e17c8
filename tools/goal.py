"""``mmpc goal``: send a goal pose to a running robot and follow it to convergence.

    mmpc goal 0.12 0.988 0.893 0 pi 0            # X Y Z (m, odom) and Table 1's Z-Y-X angles A B C (rad)
    mmpc goal 0.12 0.988 0.893 --quat 0 1 0 0    # or the orientation as a quaternion x y z w
    mmpc goal --robot mm1 --connect tcp/127.0.0.1:7447 -- 1.0 -0.5 0.9 -pi/2 0 0   # `--` before a -pi/..

The pose of ``ee_link`` goes out once on ``mmpc/<robot>/reference`` (geometry_msgs/PoseStamped,
latched: this command answers ``get``s while it runs; stamped with the robot's latest ``clock``
sample, the wall clock when there is none: the planner does not judge the stamp), then the
command follows the planner: its answer on ``events`` (``goal ... goal=<n>`` accepted as version
n, or ``goal_rejected <reason>``), a progress line a second from ``solver_stats`` (position
error, E^theta = 3 - tr(R R_r^T)), and the end of this goal (``converged ... goal=<n>`` or
``gave_up ... goal=<n>``). The angles: R = Rz(A) Ry(B) Rx(C), numbers or ``[k*]pi[/n]``.

Exit: 0 when the planner reports ``converged`` for this goal; 1 when it rejects it or gives up
(its reason printed), when another goal replaces it, or after ``--timeout-s`` (default 300 s of
wall time); 2 on bad input (one line).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from mmpc.model import frames
from mmpc.errors import ConfigError
from mmpc.model.pose import quat_from_rot, rot_from_quat, rot_zyx
from mmpc.model.scenarios import parse_number
from mmpc.msgs import topics

__all__ = ["GoalRequest", "GoalWatcher", "parse_goal", "add_arguments", "run"]

PROGRESS_PERIOD_S = 1.0  # wall time between progress lines


@dataclass(frozen=True)
class GoalRequest:
    p_world_m: np.ndarray   # (3,) ee_link position in the frame, m
    R_world_ee: np.ndarray  # (3, 3)
    frame_id: str

    def describe(self) -> str:
        q = ", ".join(f"{v:.4g}" for v in quat_from_rot(self.R_world_ee))
        return f"p=[{', '.join(f'{v:.4g}' for v in self.p_world_m)}] m, quat xyzw=[{q}] in {self.frame_id}"


def _number(text: str, where: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = parse_number(str(text), where)
    if not math.isfinite(x):
        raise ConfigError(f"{where}: expected a finite number, got {text!r}")
    return x


def parse_goal(values: list[str], quat: list[str] | None = None, frame_id: str = frames.ODOM_FRAME) -> GoalRequest:
    """``X Y Z A B C`` (Table 1's Z-Y-X angles) or ``X Y Z`` with ``quat`` = x y z w (normalised)."""
    want = 3 if quat is not None else 6
    if len(values) != want:
        form = "X Y Z with --quat x y z w" if quat is not None else "X Y Z A B C (or X Y Z --quat x y z w)"
        raise ConfigError(f"goal: expected {form}, got {len(values)} value(s): {' '.join(values) or '(none)'}")
    names = ["X", "Y", "Z", "A", "B", "C"]
    nums = [_number(v, f"goal {names[i]}") for i, v in enumerate(values)]
    if quat is not None:
        qv = np.array([_number(v, f"goal --quat {n}") for v, n in zip(quat, "xyzw")])
        norm = float(np.linalg.norm(qv))
        if not norm > 1e-9:
            raise ConfigError(f"goal --quat: expected a non-zero quaternion x y z w, got {' '.join(quat)}")
        R = rot_from_quat(qv / norm)
    else:
        R = rot_zyx(*nums[3:])
    if not frame_id:
        raise ConfigError("goal --frame: expected a frame name, got ''")
    return GoalRequest(np.array(nums[:3]), R, frame_id)


@dataclass(frozen=True)
class Verdict:
    code: int      # the exit code
    message: str   # what to print


class GoalWatcher:
    """What the planner says of the goal this command sent (pure: fed the events in arrival order)."""

    def __init__(self) -> None:
        self.version: int | None = None  # the planner's version of our goal, once accepted
        self.done: Verdict | None = None

    @staticmethod
    def _version(detail: str) -> int | None:
        for word in reversed(detail.split()):
            if word.startswith("goal="):
                try:
                    return int(word[5:])
                except ValueError:
                    return None
        return None

    def on_event(self, text: str) -> str | None:
        """Feed one ``events`` string (after the reference went out); returns a line to print, if any."""
        if self.done is not None:
            return None
        word, _, detail = text.partition(" ")
        if self.version is None:
            if word == "goal_rejected":
                self.done = Verdict(1, f"REJECTED by the planner: {detail}")
                return self.done.message
            if word == "goal":
                self.version = self._version(detail)
                return f"accepted by the planner as goal {self.version}: {detail}"
            return None
        version = self._version(detail)
        if word == "converged" and version == self.version:
            self.done = Verdict(0, f"converged: {detail}")
        elif word == "gave_up" and version == self.version:
            self.done = Verdict(1, f"GAVE UP on the goal: {detail}")
        elif word == "goal" and version is not None and version != self.version:
            self.done = Verdict(1, f"replaced by another goal before converging: {detail}")
        elif word in ("stuck", "recovered") and version == self.version:
            return f"{word}: {detail}"
        return self.done.message if self.done else None


def progress_line(stats_msg, t0_s: float) -> str:
    return (f"t={time.monotonic() - t0_s:6.1f} s  e_p={stats_msg.position_error_m * 1e3:10.3f} mm  "
            f"E^theta={stats_msg.orientation_error:.2e}  solver {stats_msg.status_text or stats_msg.status}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("pose", nargs="*", metavar="X Y Z [A B C]",
                        help="position in the frame (m) and Table 1's Z-Y-X angles (rad; pi/2 works)")
    parser.add_argument("--quat", nargs=4, metavar=("QX", "QY", "QZ", "QW"), help="orientation as a quaternion")
    parser.add_argument("--frame", default=frames.ODOM_FRAME, help="the pose's frame_id (default odom)")
    parser.add_argument("--robot", default=topics.DEFAULT_ROBOT, help=f"robot name (default {topics.DEFAULT_ROBOT})")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="zenoh endpoint of the router to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE.json5", help="zenoh config file used as the base")
    parser.add_argument("--timeout-s", type=float, default=300.0, help="give up after this long, wall (default 300 s)")


def run(args: argparse.Namespace) -> int:
    req = parse_goal(list(args.pose), args.quat, args.frame)
    if not (math.isfinite(args.timeout_s) and args.timeout_s > 0):
        raise ConfigError(f"--timeout-s: expected a number > 0, got {args.timeout_s}")
    topics.check_robot_name(args.robot)
    from mmpc.planner.messages import reference_msg
    from mmpc.runtime.session import ZenohParams, open_session, session_params_from_args
    from mmpc.runtime.wire import Inbox, Outbox

    print(f"goal for {args.robot}: {req.describe()}", flush=True)
    try:
        session = open_session(session_params_from_args(ZenohParams(), connect=args.connect,
                                                        config_file=args.zenoh_config))
    except ConnectionError as exc:
        print(f"mmpc goal: error: {exc}", file=sys.stderr)
        return 1
    watcher = GoalWatcher()
    try:
        events = Inbox(session, "events", args.robot, depth=1024)
        stats = Inbox(session, "solver_stats", args.robot, depth=64, check_stamps=False)
        clock = Inbox(session, "clock", args.robot, depth=4, check_stamps=False)
        out = Outbox(session, "reference", args.robot)
        time.sleep(0.3)  # let the subscriptions meet the router before the put
        while events.try_recv() is not None:  # what was said before our goal is not about it
            pass
        last_clock = None
        while (rx := clock.try_recv()) is not None:
            last_clock = rx
        stamp_ns = (last_clock.msg.clock.sec * 1_000_000_000 + last_clock.msg.clock.nanosec
                    if last_clock is not None else time.time_ns())
        out.put(reference_msg(stamp_ns, req.p_world_m, req.R_world_ee, req.frame_id))
        t0 = time.monotonic()
        next_line = t0 + PROGRESS_PERIOD_S
        latest = None
        while watcher.done is None and time.monotonic() - t0 < args.timeout_s:
            out.serve_queries()
            busy = False
            while (rx := events.try_recv()) is not None:
                busy = True
                line = watcher.on_event(rx.msg.data)
                if line:
                    print(line, flush=True)
            while (rx := stats.try_recv()) is not None:
                busy, latest = True, rx.msg
            if latest is not None and watcher.version is not None and time.monotonic() >= next_line:
                print(progress_line(latest, t0), flush=True)
                next_line = time.monotonic() + PROGRESS_PERIOD_S
            if not busy:
                time.sleep(0.01)
    finally:
        session.close()
    if watcher.done is None:
        said = "accepted, not converged" if watcher.version is not None else "no answer from the planner"
        print(f"mmpc goal: timed out after {args.timeout_s:g} s ({said})", file=sys.stderr)
        return 1
    if latest is not None and watcher.done.code == 0:
        print(progress_line(latest, t0), flush=True)
    return watcher.done.code


if __name__ == "__main__":
    from mmpc.cli import main

    sys.exit(main(["goal", *sys.argv[1:]]))
