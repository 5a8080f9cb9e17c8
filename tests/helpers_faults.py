"""The whole stack as processes, a recorder beside it, and the measurements the fault tests make.

    stack = Stack.start(tmp_path, robot, nodes={"plant": {}, "estimator": {}, "planner": {...}})
    rec = stack.recorder(["cmd", "joint_states", "diagnostics", "events"])
    rec.until(lambda: rec.moving())                    # the robot is under way
    os.kill(stack.pid("planner"), signal.SIGKILL)      # the fault
    ...
    t0 = rec.plant_time_at(last_cmd.arrival_ns)        # the plant's clock when the last command came
    stop = first_stop_after(rec["joint_states"], t0)   # first stamp from which every speed stays ~0

``Stack`` runs ``mmpc launch`` on a launch file written here (its own router on a free port,
or an external one), so the launcher's restart policy is the one under test. Node pids are
found among the launcher's descendants by their ``--name``; only those processes are signalled.
Times are the stamps on the wire (integer ns; in realtime the wall-anchored simulation time).
"""
from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from mmpc.runtime.testing import TestSession, _Process, free_port, mmpc_command

#: A joint (arm rad/s, wheel rad/s) counts as stopped below this speed.
ARM_STOPPED_RAD_S = 1e-3
WHEEL_STOPPED_RAD_S = 1e-2

#: Scenario 1's start with a goal 0.8 m ahead and 0.1 m lower: a short, real motion of base and arm.
#: (It was 0.4 m lower, z = 1.0 m with the tool up: that needs the upper arm down across the
#: chassis, and with the arm kept off the robot's body the planner ends 79 mm short and gives up;
#: at 1.3 m it converges in lockstep at 43 s with no contact.)
SHORT_SCENARIO = {
    "initial_base_pose": [1.870836695541556, 0.0, 0.0],
    "initial_q": [0.0, -0.1736032339110978, 0.0, 0.457539076097063, 0.0, -0.2839358421859652, 0.0],
    "reference_pose_zyx": [1.2, 0.3, 1.3, 0.0, 0.0, 0.0],
}
#: Convergence a test can wait for (the paper's 1 mm / 1e-5 takes a minute of simulated time).
LOOSE_CONVERGENCE = {"position_threshold_m": 0.01, "orientation_threshold": 1e-3, "hold_s": 0.3}


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        for c in children.get(p, []):
            out.append(c)
            todo.append(c)
    return out


def cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


class Stack:
    """``mmpc launch`` of a generated launch file."""

    def __init__(self, path: Path, spec: dict, log_path: Path, endpoint: str, argv_prefix: list[str] = ()) -> None:
        self.path, self.spec, self.endpoint = path, spec, endpoint
        self.robot = spec["robot"]
        self.process = _Process([*argv_prefix, *mmpc_command("launch", str(path))], log_path)
        self.sessions: list[TestSession] = []

    @classmethod
    def start(cls, tmp: Path, robot: str, nodes: dict[str, dict], *, timing: str = "realtime",
              scenario: Any = None, router: dict | None = None, extra: dict | None = None,
              name: str = "stack", argv_prefix: list[str] = ()) -> "Stack":
        endpoint = (router or {}).get("endpoint") or f"tcp/127.0.0.1:{free_port()}"
        spec = {"description": f"fault test {name}", "robot": robot, "timing": timing,
                "scenario": SHORT_SCENARIO if scenario is None else scenario,
                "router": {"mode": "start", **(router or {}), "endpoint": endpoint},
                "shutdown": {"sigint_timeout_s": 5.0, "sigterm_timeout_s": 3.0},
                "nodes": nodes, **(extra or {})}
        if spec["scenario"] is False:
            del spec["scenario"]
        path = tmp / f"{name}.yaml"
        path.write_text(yaml.safe_dump(spec, sort_keys=False))
        return cls(path, spec, tmp / f"{name}.log", endpoint, list(argv_prefix))

    # -- processes
    def pid(self, instance: str, timeout_s: float = 30.0, exclude: tuple[int, ...] = ()) -> int:
        """The pid of node ``instance`` (a descendant of the launcher run with ``--name instance``)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for p in descendants(self.process.pid):
                argv = cmdline(p)
                if (p not in exclude and "--name" in argv and argv[argv.index("--name") + 1] == instance
                        and "--robot" in argv and argv[argv.index("--robot") + 1] == self.robot):
                    return p
            time.sleep(0.05)
        raise TimeoutError(f"no process for node {instance}:\n{self.output()[-3000:]}")

    def signal(self, instance: str, sig: int) -> int:
        pid = self.pid(instance)
        os.kill(pid, sig)
        return pid

    def output(self) -> str:
        return self.process.output()

    def alive(self) -> bool:
        return self.process.alive()

    def session(self) -> TestSession:
        s = TestSession(self.endpoint, self.robot)
        self.sessions.append(s)
        return s

    def recorder(self, names: list[str]) -> "Recorder":
        return Recorder(self.session(), names)

    def wait_nodes(self, names: list[str], timeout_s: float = 120.0) -> None:
        s = self.sessions[0] if self.sessions else self.session()
        deadline = time.monotonic() + timeout_s
        for n in names:
            while not s.node_alive(n):
                if not self.alive() or time.monotonic() > deadline:
                    raise RuntimeError(f"node {n} not up:\n{self.output()[-4000:]}")
                time.sleep(0.1)

    def stop(self) -> int:
        for s in self.sessions:
            s.close()
        return self.process.stop(signal.SIGINT, timeout_s=30.0)


@dataclass
class Sample:
    stamp_ns: int  # header stamp (or Clock.clock)
    arrival_ns: int  # wall clock when the recorder pulled it
    msg: Any
    gid: bytes = b""  # the publisher's (a restarted node has a new one)


@dataclass
class Recorder:
    """Every sample of some topics, pulled from lossless FIFOs whenever :meth:`poll` runs."""

    session: TestSession
    names: list[str]
    streams: dict[str, list[Sample]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for n in self.names:
            self.session.subscribe(n)
            self.streams[n] = []

    def poll(self) -> None:
        for n in self.names:
            inbox = self.session.subscribe(n)
            while (rx := inbox.try_recv()) is not None:
                self.streams[n].append(Sample(rx.stamp_ns or 0, rx.receive_ns, rx.msg, bytes(rx.gid or b"")))

    def until(self, predicate: Callable[[], bool], timeout_s: float, what: str = "condition",
              alive: Callable[[], bool] = lambda: True) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            self.poll()
            if predicate():
                return
            if time.monotonic() > deadline or not alive():
                raise TimeoutError(f"{what} not reached within {timeout_s} s")
            time.sleep(0.02)

    def run_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.poll()
            time.sleep(0.02)

    # -- views
    def __getitem__(self, name: str) -> list[Sample]:
        return self.streams[name]

    def events(self, word: str | None = None) -> list[Sample]:
        return [s for s in self.streams.get("events", []) if word is None or s.msg.data.split(" ", 1)[0] == word]

    def statuses(self, name: str) -> list[tuple[int, Any]]:
        """``(arrival_ns, DiagnosticStatus)`` of every status named ``name`` received."""
        return [(s.arrival_ns, st) for s in self.streams.get("diagnostics", []) for st in s.msg.status if st.name == name]

    def plant_time_at(self, arrival_ns: int) -> int:
        """The plant's time (stamp of its newest joint state) when this recorder had a sample at
        ``arrival_ns``: compares a command's arrival with the plant's own (simulation) clock, on
        which its watchdog runs, whatever the offset between that clock and the wall clock."""
        js = last_before(self.streams["joint_states"], arrival_ns)
        if js is None:
            raise ValueError("no joint state before that time")
        return js.stamp_ns

    def moving(self, n: int = 5) -> bool:
        """The last ``n`` joint states all show some joint moving."""
        js = self.streams.get("joint_states", [])
        return len(js) >= n and all(not stopped(s.msg) for s in js[-n:])


def _attrs(value):
    """Plain data (``codec.to_plain``) back as attribute access: ``msg.header.stamp.sec``."""
    from types import SimpleNamespace

    if isinstance(value, dict):
        return SimpleNamespace(**{k: _attrs(v) for k, v in value.items()})
    if isinstance(value, list):
        return [_attrs(v) for v in value]
    return value


class FileRecorder(Recorder):
    """A :class:`Recorder` fed by the JSON lines of a recording probe running elsewhere (another
    network namespace: ``helpers_netns.py record``); :meth:`poll` reads what was appended."""

    def __init__(self, path: Path, names: list[str]) -> None:
        self.session, self.names, self.path = None, names, Path(path)
        self.streams = {n: [] for n in names}
        self._offset = 0

    def poll(self) -> None:
        import json

        if not self.path.exists():
            return
        with open(self.path) as f:
            f.seek(self._offset)
            while True:
                line = f.readline()
                if not line.endswith("\n"):
                    break
                self._offset += len(line.encode())
                d = json.loads(line)
                self.streams[d["topic"]].append(Sample(d["stamp_ns"], d["arrival_ns"], _attrs(d["msg"]),
                                                       bytes.fromhex(d["gid"])))


def speeds(msg) -> tuple[np.ndarray, np.ndarray]:
    """(arm qdot rad/s, wheel omega rad/s) of a JointState (arm joints first, then wheels)."""
    v = np.asarray(msg.velocity, float)
    arm = np.array([v[i] for i, n in enumerate(msg.name) if n.startswith("wam_")])
    wheels = np.array([v[i] for i, n in enumerate(msg.name) if not n.startswith("wam_")])
    return arm, wheels


def stopped(msg) -> bool:
    arm, wheels = speeds(msg)
    return bool(np.all(np.abs(arm) < ARM_STOPPED_RAD_S) and np.all(np.abs(wheels) < WHEEL_STOPPED_RAD_S))


def first_stop_after(joint_states: list[Sample], t_ns: int, until_ns: int | None = None) -> int | None:
    """Stamp of the first joint state at or after ``t_ns`` from which every later one (up to
    ``until_ns``) shows all joints stopped; None if the robot never stays stopped."""
    window = [s for s in joint_states if s.stamp_ns >= t_ns and (until_ns is None or s.stamp_ns < until_ns)]
    first = None
    for s in window:
        if stopped(s.msg):
            first = s.stamp_ns if first is None else first
        else:
            first = None
    return first


def last_before(samples: list[Sample], t_ns: int, key: Callable[[Sample], int] = lambda s: s.arrival_ns) -> Sample | None:
    before = [s for s in samples if key(s) <= t_ns]
    return before[-1] if before else None


def values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def within_limits(joint_states: list[Sample], lower: np.ndarray, upper: np.ndarray, tol_rad: float = 1e-3) -> list[str]:
    """Arm joint positions outside [lower - tol, upper + tol] (a list of findings, empty if none)."""
    bad = []
    for s in joint_states:
        q = np.array([p for p, n in zip(s.msg.position, s.msg.name) if n.startswith("wam_")])
        out = (q < lower - tol_rad) | (q > upper + tol_rad)
        if out.any():
            bad.append(f"t={s.stamp_ns * 1e-9:.3f}s q={np.round(q, 4).tolist()}")
    return bad


def speed_violations(joint_states: list[Sample], qdot_max: np.ndarray, tol: float = 0.02) -> list[str]:
    """Arm speeds over their limits by more than ``tol`` (relative)."""
    bad = []
    for s in joint_states:
        arm, _ = speeds(s.msg)
        if np.any(np.abs(arm) > (1.0 + tol) * qdot_max):
            bad.append(f"t={s.stamp_ns * 1e-9:.3f}s qdot={np.round(arm, 3).tolist()}")
    return bad


def speed_over_limit_unsaturated(joint_states: list[Sample], qdot_max: np.ndarray, effort_max: np.ndarray,
                                 tol: float = 0.02) -> list[str]:
    """Arm speeds over their limits by more than ``tol`` while that joint's effort (the torque its
    drive applied, JointState.effort) was below its limit: not explained by a saturated drive
    (a drive at full torque can be back-driven past an in-U target: a tracking event)."""
    bad = []
    for s in joint_states:
        arm, _ = speeds(s.msg)
        tau = np.array([e for e, n in zip(s.msg.effort, s.msg.name) if n.startswith("wam_")])
        over = (np.abs(arm) > (1.0 + tol) * qdot_max) & (np.abs(tau) < 0.999 * effort_max)
        if over.any():
            bad.append(f"t={s.stamp_ns * 1e-9:.3f}s qdot={np.round(arm, 3).tolist()} effort={np.round(tau, 1).tolist()}")
    return bad


def ee_box_violations(poses: list[Sample], lower, upper, tol_m: float = 1e-3) -> list[str]:
    bad = []
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    for s in poses:
        p = s.msg.pose.position
        xyz = np.array([p.x, p.y, p.z])
        if np.any(xyz < lo - tol_m) or np.any(xyz > hi + tol_m):
            bad.append(f"t={s.stamp_ns * 1e-9:.3f}s p={np.round(xyz, 4).tolist()}")
    return bad


def fmt_s(ns: int | None) -> str:
    return "-" if ns is None else f"{ns * 1e-9:.3f} s"


def report_line(fault: str, **figures) -> str:
    """One line a test prints for the README's fault table (run pytest with -s to see them)."""
    parts = ", ".join(f"{k}={v}" for k, v in figures.items())
    line = f"FAULT-TABLE | {fault} | {parts}"
    print(line, flush=True)
    out = os.environ.get("MMPC_FAULT_TABLE")
    if out:
        with open(out, "a") as f:
            f.write(line + "\n")
    return line


__all__ = ["Stack", "Recorder", "Sample", "SHORT_SCENARIO", "LOOSE_CONVERGENCE", "speeds", "stopped",
           "first_stop_after", "last_before", "values", "within_limits",
           "speed_violations", "speed_over_limit_unsaturated", "ee_box_violations", "report_line", "fmt_s", "FileRecorder"]
