"""``mmpc bench --logger``: how many samples a second the logger records without loss, and replay speed.

Four measurements with a Command-sized sample (``mmpc_msgs/msg/Command``, 117 bytes of CDR):

1. **core** (in process, no zenoh): ``McapRecorder.record`` on a temporary file, with the
   node's chunk and fsync policy. Messages/s and MB/s of payload.
2. **receive + record** (in process): a local publisher fills a zenoh FIFO subscription
   with ``--messages`` samples, then the logger's per-sample path drains it (``try_recv``,
   the sample's key, encoding, attachment and payload, ``McapRecorder.record``): what one
   logger process absorbs when it has a core to itself.
3. **node** (the logger as a process behind a router; a publisher in this process puts
   ``--messages`` samples on ``bench/ping`` as fast as it can, blocking when the logger's
   queue is full): samples/s from the first put until the logger reports all of them
   recorded; the logger's own rate from the file's first and last log times; the
   publisher's rate; and the loss the logger counted (must be 0), checked against the file.
   Publisher, router and logger share the machine's cores.
4. **replay** (``mmpc replay --max`` as a process, replaying the file of 2 into a fresh
   logger): the replay's own publishing rate, and end to end until the logger has them all.

Speed is measured here and reported, never asserted in tests.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import time
from pathlib import Path

from mmpc.model import frames

__all__ = ["add_arguments", "run", "bench_core", "bench_receive", "bench_node"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--messages", type=int, default=100_000, help="samples per measurement (default 100000)")
    parser.add_argument("--core-only", action="store_true", help="skip the measurements over zenoh")
    parser.add_argument("--no-fsync", action="store_true", help="do not fdatasync closed chunks (default: as the node)")


def _command_payload() -> bytes:
    from mmpc.msgs import codec

    msg = codec.new("mmpc_msgs/msg/Command", header=codec.header(1_700_000_000_000_000_000, frames.BASE_FRAME),
                    state_stamp=codec.ns_to_time(1_700_000_000_000_000_000),
                    base_twist=[0.05, -0.02, 0.1], joint_velocities=[0.1, -0.2, 0.3, -0.4, 0.5, -0.1, 0.2])
    return codec.encode(msg)


def bench_core(n: int, fsync: bool = True) -> dict[str, float]:
    from mmpc.logger.recorder import McapRecorder
    from mmpc.msgs import codec, topics

    payload = _command_payload()
    key, enc, gid = topics.key("bench/ping"), codec.encoding_for("mmpc_msgs/msg/Command"), bytes(16)
    atts = [codec.Attachment(i + 1, 1_700_000_000_000_000_000 + i, gid).to_bytes() for i in range(n)]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "core.mcap"
        t0 = time.perf_counter()
        with McapRecorder(path, fsync=fsync) as rec:
            for i in range(n):
                rec.record(key, enc, atts[i], payload, time.time_ns())
                if i % 256 == 0:
                    rec.tick()
        wall = time.perf_counter() - t0
        size = path.stat().st_size
    return {"messages_s": n / wall, "mb_s": n * len(payload) / wall / 1e6, "payload_bytes": len(payload),
            "file_bytes_per_msg": size / n}


def bench_receive(n: int, fsync: bool = True) -> dict[str, float]:
    import zenoh

    from mmpc.logger.recorder import McapRecorder
    from mmpc.msgs import codec, topics
    from mmpc.runtime.session import ZenohParams, open_session

    payload = _command_payload()
    session = open_session(ZenohParams(mode="peer", connect=[], listen=[]))
    try:
        sub = session.declare_subscriber(topics.robot_prefix("bench"), zenoh.handlers.FifoChannel(n + 16))
        pub = session.declare_publisher(topics.key("bench/ping", "bench"),
                                        encoding=zenoh.Encoding(codec.encoding_for("mmpc_msgs/msg/Command")))
        gid = bytes(16)
        for i in range(n):
            pub.put(payload, attachment=codec.Attachment(i + 1, time.time_ns(), gid).to_bytes())
        put = zenoh.SampleKind.PUT
        with tempfile.TemporaryDirectory() as d, McapRecorder(Path(d) / "rx.mcap", fsync=fsync) as rec:
            t0 = time.perf_counter()
            k = 0
            while (sample := sub.try_recv()) is not None:
                if sample.kind != put:
                    continue
                att = None if sample.attachment is None else sample.attachment.to_bytes()
                rec.record(str(sample.key_expr), str(sample.encoding), att, sample.payload.to_bytes(), time.time_ns())
                k += 1
                if k % 256 == 0:
                    rec.tick()
            wall = time.perf_counter() - t0
    finally:
        session.close()
    return {"messages_s": k / wall, "mb_s": k * len(payload) / wall / 1e6, "received": float(k)}


def _wait_recorded(session, n: int, instance: str, timeout_s: float) -> dict[str, str]:
    from mmpc.runtime.testing import diagnostics_values

    st = session.wait_for_diagnostics(
        lambda s: s.name == f"{instance}: recording" and int(diagnostics_values(s)["messages"]) >= n, timeout_s)
    return diagnostics_values(st)


def bench_node(n: int, fsync: bool = True, keep: Path | None = None) -> dict[str, float]:
    """The logger as a process; returns rates and the file it wrote (kept in ``keep``)."""
    from mmpc.logger.samples import read_samples
    from mmpc.runtime.testing import RouterProcess, TestSession, start_node_process

    payload = _command_payload()
    work = Path(tempfile.mkdtemp(prefix="mmpc-bench-logger-")) if keep is None else keep
    out: dict[str, float] = {}
    router = RouterProcess.start(log_path=work / "router.log")
    try:
        with TestSession(router.endpoint, "bench") as session:
            session.subscribe("diagnostics")
            path = work / "node.mcap"
            logger = start_node_process("logger", endpoint=router.endpoint, robot="bench", log_path=work / "logger.log",
                                        params={"out": str(path), "fsync": fsync})
            logger.wait_ready(session, 60)
            pub = session.outbox("bench/ping")
            pub.put_payload(payload)  # warm up the route
            _wait_recorded(session, 1, "logger", 30)
            t0 = time.perf_counter()
            for _ in range(n):
                pub.put_payload(payload)
            t_pub = time.perf_counter() - t0
            values = _wait_recorded(session, n + 1, "logger", 600)
            t_all = time.perf_counter() - t0
            logger.stop()
            log_ns = [s.log_time_ns for s in read_samples(path, ["/bench/ping"])]
            in_file = len(log_ns)
            logger_rate = (in_file - 2) / ((log_ns[-1] - log_ns[1]) * 1e-9)  # from the first timed sample on
            out.update({"messages_s": n / t_all, "mb_s": n * len(payload) / t_all / 1e6, "logger_messages_s": logger_rate,
                        "publisher_messages_s": n / t_pub, "lost": float(values["lost"]),
                        "in_file": float(in_file), "sent": float(n + 1)})

            # replay the file at --max into a fresh logger
            path2 = work / "replayed.mcap"
            logger2 = start_node_process("logger", name="logger2", endpoint=router.endpoint, robot="bench",
                                         log_path=work / "logger2.log", params={"out": str(path2), "fsync": fsync})
            logger2.wait_ready(session, 60)
            from mmpc.runtime.testing import mmpc_command

            t0 = time.perf_counter()
            res = subprocess.run(mmpc_command("replay", str(path), "--max", "--topics", "/bench/ping",
                                              "--connect", router.endpoint, "--delay-s", "0.3", "--linger-s", "0"),
                                 capture_output=True, text=True, timeout=600)
            if res.returncode != 0:
                raise RuntimeError(f"mmpc replay failed: {res.stderr.strip()}")
            _wait_recorded(session, n + 1, "logger2", 600)
            t_all2 = time.perf_counter() - t0 - 0.3
            logger2.stop()
            stdout = res.stdout.strip()
            replay_rate = float(stdout.split("(")[1].split(" samples/s")[0])
            out.update({"replay_messages_s": replay_rate, "replay_end_to_end_messages_s": (n + 1) / t_all2})
    finally:
        router.stop()
    return out


def run(args: argparse.Namespace) -> int:
    fsync = not args.no_fsync
    core = bench_core(args.messages, fsync)
    print(f"logger core (McapRecorder.record, fsync={fsync}): {core['messages_s']:,.0f} msgs/s, "
          f"{core['mb_s']:.1f} MB/s of payload ({core['payload_bytes']} B Command; "
          f"{core['file_bytes_per_msg']:.1f} B/msg on disk)")
    if args.core_only:
        return 0
    rx = bench_receive(args.messages, fsync)
    print(f"receive + record in one process: {rx['messages_s']:,.0f} msgs/s, {rx['mb_s']:.1f} MB/s")
    node = bench_node(args.messages, fsync)
    print(f"logger node over zenoh: {node['messages_s']:,.0f} msgs/s end to end, {node['mb_s']:.2f} MB/s "
          f"(logger {node['logger_messages_s']:,.0f} msgs/s by its log times, publisher "
          f"{node['publisher_messages_s']:,.0f} msgs/s); lost {node['lost']:.0f}, "
          f"{node['in_file']:.0f} of {node['sent']:.0f} in the file")
    print(f"replay --max: {node['replay_messages_s']:,.0f} msgs/s published; "
          f"{node['replay_end_to_end_messages_s']:,.0f} msgs/s end to end into a second logger")
    print(f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    return 0
