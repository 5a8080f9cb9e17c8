"""The logger node: the thin shell around ``mmpc.logger.recorder.McapRecorder``.

    mmpc node logger --set out=runs/                 # -> runs/run_20250101-120000.mcap
    mmpc node logger --set out=runs/demo.mcap --set launch_config=launch_configs/demo.yaml

Subscribes to everything under the robot's prefix, ``mmpc/<robot>/**`` (unknown keys too:
the recorder needs only key, encoding and attachment, no topic table), with a blocking FIFO
(a full queue back-pressures the publishers instead of dropping), and asks once with a
``get`` for the last sample of every latched topic (``robot_description``, ``tf_static``,
``reference``) so that a logger started late still records them. On the ros2 wire the prefix
is ``<domain>/<robot>/**`` and the latched samples come from an AdvancedSubscriber with
history on each latched topic of the table (what a transient-local ROS 2 subscription does);
the logger then also holds an ``MS`` liveliness token for every topic of the table. Each loop pass writes up to
``batch`` samples; the log time is when the loop takes the sample from the queue. The
recorder's ``tick`` runs every pass (chunk age, periodic loss counts).

Diagnostics ``<instance>: recording``: file, messages, MB, loss per publisher stream (WARN
while samples are being lost). Events: ``recording <path>`` at start, ``recorded <path>
messages=N lost=L`` at the end. SIGINT/SIGTERM: what arrives in the next 0.3 s and the queue are written and the file finished
(summary and index); after a SIGKILL, ``mmpc recover FILE``.
"""
from __future__ import annotations

import json
import time
from datetime import datetime
from pathlib import Path

import zenoh
import zenoh.ext

from mmpc.errors import ConfigError
from mmpc.logger.params import LoggerParams
from mmpc.logger.recorder import META_URDF, McapRecorder, RecorderError, RunInfo, git_describe
from mmpc.msgs import codec, topics
from mmpc.runtime import diagnostics as diag
from mmpc.runtime.node import Node

__all__ = ["LoggerNode", "run_path"]

_URDF_KEY_NAME = "robot_description"
_PUT = zenoh.SampleKind.PUT
_FINAL_DRAIN_S = 5.0  # at most this long to write what is still queued at SIGINT/SIGTERM
# ... after listening this long for what is still in flight: the launcher stops the graph on a
# ``stop_on_event`` event that it and the logger receive at the same time, so without it the
# event that ended the run (``gave_up``) could miss the run's own log
_FINAL_LINGER_S = 0.3


def run_path(out: str, now: datetime | None = None) -> Path:
    """The file of this run: ``out`` itself if it ends in ``.mcap``, else ``out/run_<time>.mcap``
    (with ``_2``, ``_3``, ... if that name is taken). Never an existing file."""
    path = Path(out)
    if path.suffix == ".mcap":
        if path.exists():
            raise RecorderError(f"{path}: exists already (the logger never overwrites a log)")
        path.parent.mkdir(parents=True, exist_ok=True)
        return path
    path.mkdir(parents=True, exist_ok=True)
    stem = f"run_{(now or datetime.now()).strftime('%Y%m%d-%H%M%S')}"
    candidate, n = path / f"{stem}.mcap", 1
    while candidate.exists():
        n += 1
        candidate = path / f"{stem}_{n}.mcap"
    return candidate


def _read_param_file(name: str, path: str) -> str:
    if not path:
        return ""
    try:
        return Path(path).read_text()
    except OSError as exc:
        raise ConfigError(f"logger param '{name}': {path}: cannot read ({exc.strerror or exc})") from None


def _launch_text(path: str) -> str:
    """The launch file and every file it includes, in merge order, each under a ``# --- path`` line
    (so that the log holds the whole graph, not only a few lines naming ``common.yaml``)."""
    text = _read_param_file("launch_config", path)
    if not text:
        return ""
    from mmpc.runtime.launch_file import load_launch_file

    try:
        files = load_launch_file(path).files
    except Exception:  # noqa: BLE001 - not a launch file we can resolve: record it as it is
        return text
    return "\n".join(f"# --- {f}\n{Path(f).read_text()}" for f in files)


class LoggerNode(Node):
    kind = "logger"
    Params = LoggerParams

    def setup(self) -> None:
        p: LoggerParams = self.params
        self.path = run_path(p.out)
        launch_text = _launch_text(p.launch_config)
        urdf_text = _read_param_file("urdf", p.urdf)
        extra = {"timing": self.ctx.timing, "instance": self.name}
        if self.ctx.scenario is not None:
            extra["scenario_json"] = json.dumps(self.ctx.scenario)
            sc = self.ctx.scenario if isinstance(self.ctx.scenario, dict) else {}
            name = sc.get("name") or (f"scenario {sc['id']}" if sc.get("id") is not None else None)  # inline: none
            if name:
                extra["scenario"] = str(name)  # the report's name for the run
        run = RunInfo(robot=self.robot, seed=self.ctx.seed, launch_config_path=p.launch_config,
                      launch_config_text=launch_text, urdf_path=p.urdf, urdf_text=urdf_text,
                      git_describe=git_describe(), extra=extra)
        robots = list(p.robots or [self.robot])
        for r in robots:
            topics.check_robot_name(r)
        if len(robots) > 1 and self.layout.is_ros2:
            raise ConfigError("logger param 'robots': several robots are recorded on the mmpc wire only (got wire ros2)")
        if len(robots) > 1:
            run.extra["robots"] = ",".join(robots)
        self.recorder = McapRecorder(self.path, run, chunk_size=p.chunk_size_bytes, chunk_max_age_s=p.chunk_max_age_s,
                                     loss_period_s=p.loss_period_s, fsync=p.fsync, namespaced=len(robots) > 1)
        self._urdf_recorded = bool(urdf_text)
        self._urdf_key = self.layout.key(topics.topic(_URDF_KEY_NAME))
        self.skipped_non_put = 0
        session = self._session()
        prefix = self.layout.prefix()
        self._sub = session.declare_subscriber(prefix, zenoh.handlers.FifoChannel(p.depth))
        self._more_subs = [session.declare_subscriber(topics.robot_prefix(r), zenoh.handlers.FifoChannel(p.depth))
                           for r in robots if r != self.robot]  # the other robots of the file
        self._more_latched: list[zenoh.handlers.Handler[zenoh.Reply] | None] = [
            session.get(topics.robot_prefix(r), zenoh.handlers.FifoChannel(256), timeout=5.0)
            for r in robots if r != self.robot]
        self._latched = None
        self._latched_keys = {topics.key(t.name, r) for t in topics.TOPICS.values() if t.latched for r in robots} | \
            {self.layout.key(t) for t in topics.TOPICS.values() if t.latched}
        self._history: list = []  # ros2 wire: one AdvancedSubscriber a latched topic
        if self.layout.is_ros2:
            for t in topics.TOPICS.values():
                self.declare_ros_subscription(t.name)
                if t.latched:
                    self._history.append(zenoh.ext.declare_advanced_subscriber(
                        session, self.layout.key(t), zenoh.handlers.FifoChannel(64),
                        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
                        subscriber_detection=True))
        else:
            self._latched = session.get(prefix, zenoh.handlers.FifoChannel(256), timeout=5.0)
        self.every(self.ctx.diagnostics_period_s, self._report, wall=True)

    def on_start(self) -> None:
        self.log(f"recording {self.path}")
        self.emit_event("recording", str(self.path))
        self._report(0)

    # ------------------------------------------------------------------ the loop
    def spin_once(self) -> bool:
        n = self._drain(self.params.batch)
        self._drain_latched()
        self.recorder.tick()
        return super().spin_once() or n > 0

    def _drain(self, max_n: int | None, until_s: float = float("inf")) -> int:
        """Up to ``max_n`` samples; with several robots, turn by turn (64 each), so that no robot's
        traffic waits behind another's."""
        n = 0
        subs = [self._sub, *self._more_subs]
        while subs and (max_n is None or n < max_n) and time.monotonic() < until_s:
            for sub in list(subs):
                turn = 64 if self._more_subs else 256
                for _ in range(turn if max_n is None else max(min(turn, max_n - n), 0)):
                    sample = sub.try_recv()
                    if sample is None:
                        subs.remove(sub)
                        break
                    self._record(sample, latched=False)
                    n += 1
        return n

    def _drain_latched(self) -> None:
        for sub in self._history:  # history and live samples of a latched topic (duplicates skipped)
            while (sample := sub.try_recv()) is not None:
                self._record(sample, latched=True)
        for i, replies in enumerate(self._more_latched):  # the other robots' latched samples
            if replies is None:
                continue
            try:
                while (reply := replies.try_recv()) is not None:
                    if reply.ok is not None:
                        self._record(reply.ok, latched=True)
            except Exception:  # the query is over
                self._more_latched[i] = None
        if self._latched is None:
            return
        while True:
            try:
                reply = self._latched.try_recv()
            except Exception:  # the query is over
                self._latched = None
                return
            if reply is None:
                return
            if reply.ok is not None:
                self._record(reply.ok, latched=True)

    def _record(self, sample: zenoh.Sample, *, latched: bool) -> None:
        if sample.kind != _PUT:
            self.skipped_non_put += 1
            return
        key = str(sample.key_expr)
        attachment = None if sample.attachment is None else sample.attachment.to_bytes()
        # a latched sample may come twice (live and as history / a reply): keep the first
        if (latched or key in self._latched_keys) and self.recorder.has_seen(key, attachment):
            return
        payload = sample.payload.to_bytes()
        self.recorder.record(key, str(sample.encoding), attachment, payload, time.time_ns())
        if not self._urdf_recorded and key == self._urdf_key:
            self._record_urdf(payload)

    def _record_urdf(self, payload: bytes) -> None:
        try:
            text = codec.decode(payload, topics.topic(_URDF_KEY_NAME).type).data
        except Exception as exc:  # a node never crashes on a message
            self.report("urdf", diag.WARN, f"robot_description undecodable: {exc}")
            return
        self.recorder.add_metadata(META_URDF, {"path": f"topic {self._urdf_key}", "text": text})
        self._urdf_recorded = True

    # ------------------------------------------------------------------ reporting
    def _report(self, now_ns: int) -> None:
        rec = self.recorder
        streams = rec.loss()
        lost = sum(s.lost for s in streams)
        values = {"file": str(self.path), "messages": rec.messages, "megabytes": f"{rec.bytes_in / 1e6:.3f}",
                  "lost": lost, "out_of_order": sum(s.out_of_order for s in streams),
                  "foreign_attachments": rec.foreign_attachments, "stray": sum(rec.stray.values())}
        for what, n in sorted(rec.stray.items()):  # samples not written: no schema for them
            values[f"stray {what}"] = n
        for s in streams:
            if s.lost or s.out_of_order:
                values[f"{s.topic} {s.gid[:8]}"] = f"received={s.received} lost={s.lost} out_of_order={s.out_of_order}"
        stray = sum(rec.stray.values())
        level = diag.WARN if any(rec.take_new_losses()) else diag.OK   # new since the last report
        self.report("recording", level, f"{rec.messages} messages, {lost} lost, {stray} stray", values)

    def on_stop(self) -> None:
        # what is in flight at the signal, then what was received before it, goes into the file
        # (bounded: publishers may go on)
        t_linger = time.monotonic() + _FINAL_LINGER_S
        while time.monotonic() < t_linger:
            if self._drain(None, until_s=t_linger) == 0:
                time.sleep(0.005)
        self._drain(None, until_s=time.monotonic() + _FINAL_DRAIN_S)
        self._drain_latched()
        rec = self.recorder
        lost = sum(s.lost for s in rec.loss())
        rec.close()
        self._report(0)
        self.emit_event("recorded", f"{self.path} messages={rec.messages} lost={lost}")
        self.log(f"recorded {self.path}: {rec.messages} messages, {lost} lost")
        for sub in self._history:
            sub.undeclare()
        self._sub.undeclare()
