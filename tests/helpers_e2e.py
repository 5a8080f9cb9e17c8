"""The end-to-end tests' helpers: a shipped launch file started on a port of its own, and its MCAP
log read with an independent reader (rosbags).

Nothing here uses the project's report module: the tests compare its table with what these
functions compute on their own from the same file.
"""
from __future__ import annotations

import contextlib
import json
import signal
import subprocess
from collections import defaultdict
from pathlib import Path
from typing import Iterator

import numpy as np
from rosbags.highlevel import AnyReader

from mmpc.msgs import topics
from mmpc.paths import LAUNCH_DIR
from mmpc.runtime.processes import free_port, mmpc_command

# what a run of the full stack must have recorded: every topic its nodes publish (the table's
# publisher column), plus events and diagnostics; not `reference` (a user's) nor bench topics
STACK_KINDS = ("plant", "estimator", "planner")
EXPECTED_TOPICS = {t.ros_name: t.type for t in topics.TOPICS.values()
                   if t.publisher in STACK_KINDS or t.name in ("events", "diagnostics")}


def launch_argv(launch_file: str, sets: dict[str, str]) -> tuple[str, list[str]]:
    """(router endpoint, argv) of ``mmpc launch`` of a shipped launch file on a free local port, with
    ``--set KEY=VALUE`` for each item of ``sets`` (values as JSON)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sets = {"router.endpoint": json.dumps(endpoint), **sets}
    return endpoint, mmpc_command("launch", str(LAUNCH_DIR / launch_file),
                                  *[a for k, v in sets.items() for a in ("--set", f"{k}={v}")])


@contextlib.contextmanager
def running(argv: list[str], log: Path, stop_timeout_s: float = 90.0) -> Iterator[subprocess.Popen]:
    """The stack of ``argv`` in the background, its output in ``log``; on leaving, SIGINT (and a kill
    if it has not ended ``stop_timeout_s`` later)."""
    with open(log, "w") as f:
        proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            yield proc
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=stop_timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()


def read_log(path: Path) -> dict[str, list]:
    """Every message of the file decoded by rosbags, by ROS topic: [(log_time_ns, msg), ...]."""
    out: dict[str, list] = defaultdict(list)
    with AnyReader([Path(path)]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, t_ns, raw in reader.messages():
            out[conn.topic].append((t_ns, reader.deserialize(raw, conn.msgtype)))
    out["__types__"] = types
    return out


def time_ns(t) -> int:
    """A builtin_interfaces/Time as integer nanoseconds."""
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def stamp_ns(header) -> int:
    return time_ns(header.stamp)


def rot_from_quaternion(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The rotation matrix of a unit quaternion (Hamilton convention, as geometry_msgs)."""
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def rot_zyx(a: float, b: float, c: float) -> np.ndarray:
    """R = Rz(a) Ry(b) Rx(c): Table 1's angles."""
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    Rz = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1]])
    Ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    Rx = np.array([[1, 0, 0], [0, cc, -sc], [0, sc, cc]])
    return Rz @ Ry @ Rx


def final_errors(log: dict[str, list], reference_pose_zyx) -> tuple[float, float]:
    """(|p - p_ref| m, E^theta = 3 - tr(R R_ref^T)) at the last ground-truth end-effector sample."""
    _, msg = log["/ground_truth/ee_pose"][-1]
    p, q = msg.pose.position, msg.pose.orientation
    R = rot_from_quaternion(q.x, q.y, q.z, q.w)
    ref = [float(v) for v in reference_pose_zyx]
    R_ref = rot_zyx(*ref[3:])
    return float(np.linalg.norm(np.array([p.x, p.y, p.z]) - np.array(ref[:3]))), float(3.0 - np.trace(R @ R_ref.T))


def plant_violation_episodes(log: dict[str, list]) -> dict[str, float]:
    """The plant's last ``<plant>: constraints`` status: ``violation.<name>.episodes`` values."""
    last: dict[str, float] = {}
    for _, msg in log["/diagnostics"]:
        for st in msg.status:
            if st.name.endswith(": constraints"):
                values = {kv.key: kv.value for kv in st.values}
                if any(k.startswith("violation.") for k in values):
                    last = {k: float(v) for k, v in values.items() if k.endswith(".episodes")}
    return last


def cmd_payloads(path: Path) -> list[bytes]:
    """The raw CDR payloads of every recorded ``/cmd`` message, in log order (mcap, no decoding)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [m.data for _, _, m in make_reader(f).iter_messages(topics=["/cmd"], log_time_order=True)]


def log_tail(path: str | Path, lines: int = 40) -> str:
    p = Path(path)
    return "\n".join(p.read_text(errors="replace").splitlines()[-lines:]) if p.is_file() else f"(no {p})"
