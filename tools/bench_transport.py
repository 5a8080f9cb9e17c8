"""``mmpc bench --transport``: what the wire costs.

1. **Codec**, in this process: CDR encode, decode, and the full receive check (attachment,
   decode, NaN scan, sequence and stamp bookkeeping) per message type of the topic table,
   on random messages; microseconds per message.
2. **Round trip** of a Command (117 bytes of CDR) between this process and an ``echo`` node
   process, through ``mmpc router`` on 127.0.0.1: ``bench/ping`` out, ``bench/pong`` back,
   one at a time. The echo is a normal node (its loop sleeps on the arrival doorbell); this
   side waits on its Inbox. Median, p90, p99 and max over ``--messages`` pings.
3. The same round trip against a **raw zenoh echo** (a process with one blocking
   ``recv()`` and one ``put``, no node runtime), to show what the runtime adds.
4. **Work after the put**: the raw echo again, now keeping the CPU (and the GIL) busy for
   2 ms of Python right after each ``put``, without and with the runtime's hand-off (a
   ``wire.HAND_OFF_S`` sleep right after the put), pings 20 ms apart: how long a node's work
   after a put holds its sample back, and what ``Outbox.put(..., hand_off=True)`` buys.
5. **Throughput**: Commands put back to back (congestion control ``block``) into an echo
   node that counts them; messages per second received, lossless. Twice: with the echo's
   subscription waking its loop on each arrival (the default, best latency), and with
   ``wake=False`` (the loop pulls a batch every ``poll_s``: what a logger wants).
"""
from __future__ import annotations

import argparse
import json
import signal
import statistics
import sys
import time
import timeit

import numpy as np

from mmpc.model import frames

__all__ = ["add_arguments", "run", "bench_codec", "bench_round_trip", "bench_throughput"]

WORK_AFTER_PUT_S = 0.002  # the Python work the raw echo does after its put in measurement 4


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--messages", type=int, default=2000, help="round trips per measurement (default 2000)")
    parser.add_argument("--warmup", type=int, default=200, help="round trips not counted first (default 200)")
    parser.add_argument("--throughput-messages", type=int, default=20000, help="messages for the throughput run")
    parser.add_argument("--codec-only", action="store_true", help="only the in-process codec figures")
    parser.add_argument("--codec-time-s", type=float, default=0.15, help="least time spent timing each codec figure")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def _time_us(fn, min_time_s: float = 0.15) -> float:
    """Best of 3 runs of n calls, n doubled until a run takes ``min_time_s``; us per call."""
    timer = timeit.Timer(fn)
    n = 8
    while (t := timer.timeit(n)) < min_time_s and n < 1 << 22:
        n *= 2
    return min([t] + timer.repeat(2, n)) / n * 1e6


def bench_codec(min_time_s: float = 0.15) -> dict[str, dict]:
    """Per type: CDR size (bytes) and encode / decode / receive-check times (us per message)."""
    from mmpc.msgs import codec, samples, topics
    from mmpc.runtime.inputs import TopicChecker

    rng = np.random.default_rng(0)
    out = {}
    for typename in dict.fromkeys(t.type for t in topics.TOPICS.values()):
        msg = samples.random_message(typename, rng)
        data = codec.encode(msg)
        checker = TopicChecker("bench", typename, check_stamps=False)
        enc = codec.encoding_for(typename)
        seq = iter(range(1, 10**9))

        def check():
            checker.check(data, enc, codec.Attachment(next(seq), 0, b"G" * 16).to_bytes(), "k")

        out[typename] = {"bytes": len(data), "encode_us": _time_us(lambda: codec.encode(msg), min_time_s),
                         "decode_us": _time_us(lambda: codec.decode(data, typename), min_time_s),
                         "check_us": _time_us(check, min_time_s)}
    return out


def _stats_us(samples_ns: list[int]) -> dict[str, float]:
    xs = sorted(s / 1e3 for s in samples_ns)
    q = lambda p: xs[min(len(xs) - 1, int(round(p * (len(xs) - 1))))]  # noqa: E731
    return {"n": len(xs), "median_us": statistics.median(xs), "p90_us": q(0.90), "p99_us": q(0.99),
            "max_us": xs[-1], "mean_us": statistics.fmean(xs)}


def _ping_pong(session, n: int, warmup: int, gap_s: float = 0.0) -> list[int]:
    from mmpc.msgs import codec

    session.subscribe("bench/pong")
    msg = codec.new("mmpc_msgs/msg/Command", header=codec.header(0, frames.BASE_FRAME))
    rtts = []
    for i in range(warmup + n):
        msg.header.stamp = codec.ns_to_time(time.time_ns())
        msg.joint_velocities[0] = float(i)
        t0 = time.perf_counter_ns()
        session.publish("bench/ping", msg)
        rx = session.wait_for("bench/pong", timeout=5.0, predicate=lambda rx: rx.msg.joint_velocities[0] == i)
        t1 = time.perf_counter_ns()
        if i >= warmup:
            rtts.append(t1 - t0)
        del rx
        if gap_s:
            time.sleep(gap_s)
    return rtts


def bench_round_trip(n: int, warmup: int, raw: bool = False, busy_s: float = 0.0, hand_off: bool = False,
                     gap_s: float = 0.0) -> dict[str, float]:
    """Round trip through the router to an echo process (node runtime, or raw zenoh if ``raw``,
    then with ``busy_s`` of work after its put, with or without the hand-off)."""
    import subprocess

    from mmpc.runtime.testing import RouterProcess, TestSession, start_node_process

    router = RouterProcess.start()
    try:
        with TestSession(router.endpoint, "bench") as session:
            if raw:
                proc = subprocess.Popen([sys.executable, "-m", "mmpc.tools.bench_transport", "--raw-echo",
                                         router.endpoint, "bench", str(busy_s), str(int(hand_off))],
                                        stdout=subprocess.PIPE, text=True)
                assert proc.stdout is not None  # stdout=PIPE
                assert proc.stdout.readline().strip() == "ready"
                time.sleep(0.3)
                try:
                    return _stats_us(_ping_pong(session, n, warmup, gap_s))
                finally:
                    proc.terminate()
                    proc.wait(10)
            node = start_node_process("echo", endpoint=router.endpoint, robot="bench", params={"depth": 100})
            try:
                node.wait_ready(session)
                return _stats_us(_ping_pong(session, n, warmup))
            finally:
                node.stop()
    finally:
        router.stop()


def bench_throughput(n: int, wake: bool = True) -> dict[str, float]:
    """Commands put as fast as possible into an echo node; its count of received and lost ones."""
    from mmpc.msgs import codec
    from mmpc.runtime.testing import RouterProcess, TestSession, start_node_process

    router = RouterProcess.start()
    try:
        with TestSession(router.endpoint, "bench") as session:
            node = start_node_process("echo", endpoint=router.endpoint, robot="bench",
                                      params={"depth": 1000, "answer": False, "overflow": "block", "expect": n,
                                              "wake": wake})
            try:
                node.wait_ready(session)
                session.subscribe("events")
                msg = codec.new("mmpc_msgs/msg/Command", header=codec.header(0, frames.BASE_FRAME))
                out = session.outbox("bench/ping")
                t0 = time.perf_counter()
                for i in range(n):
                    msg.header.stamp = codec.ns_to_time(time.time_ns())
                    msg.joint_velocities[0] = float(i)
                    out.put(msg)
                t_sent = time.perf_counter()
                rx = session.wait_for_event("echo_done", timeout=120)
                t_done = time.perf_counter()
                got = {k: int(v) for k, v in (kv.split("=") for kv in rx.msg.data.split()[1:])}
                return {"messages": n, "received": got["received"], "lost": got["lost"],
                        "out_of_order": got["out_of_order"], "send_rate_msg_s": n / (t_sent - t0),
                        "receive_rate_msg_s": got["received"] / (t_done - t0)}
            finally:
                node.stop()
    finally:
        router.stop()


def raw_echo(endpoint: str, robot: str, busy_s: float = 0.0, hand_off: bool = False) -> None:
    """A process that answers each bench/ping on bench/pong with plain zenoh (no node runtime);
    then, if ``busy_s``, spins that long in Python (after a hand-off sleep if ``hand_off``)."""
    from mmpc.runtime.wire import HAND_OFF_S
    import zenoh

    from mmpc.msgs.topics import key
    from mmpc.runtime.session import ZenohParams, open_session

    session = open_session(ZenohParams(connect=[endpoint]))
    sub = session.declare_subscriber(key("bench/ping", robot), zenoh.handlers.FifoChannel(100))
    pub = session.declare_publisher(key("bench/pong", robot), encoding="application/cdr;mmpc_msgs/msg/Command",
                                    express=True, congestion_control=zenoh.CongestionControl.BLOCK)
    def stop(signum, frame):
        raise SystemExit(0)  # recv() checks for signals every 100 ms

    signal.signal(signal.SIGTERM, stop)
    print("ready", flush=True)
    try:
        while True:
            s = sub.recv()
            pub.put(s.payload, attachment=s.attachment)
            if hand_off:
                time.sleep(HAND_OFF_S)
            end = time.perf_counter() + busy_s
            while time.perf_counter() < end:
                pass
    except SystemExit:
        pass
    finally:
        session.close()


def run(args: argparse.Namespace) -> int:
    results: dict = {"codec": bench_codec(args.codec_time_s)}
    if not args.codec_only:
        results["round_trip_node"] = bench_round_trip(args.messages, args.warmup)
        results["round_trip_raw_zenoh"] = bench_round_trip(args.messages, args.warmup, raw=True)
        n_work = max(50, args.messages // 5)
        for name, hand_off in (("round_trip_raw_work", False), ("round_trip_raw_work_hand_off", True)):
            results[name] = bench_round_trip(n_work, args.warmup // 5, raw=True, busy_s=WORK_AFTER_PUT_S,
                                             hand_off=hand_off, gap_s=0.02)
        results["throughput_wake"] = bench_throughput(args.throughput_messages, wake=True)
        results["throughput_batch"] = bench_throughput(args.throughput_messages, wake=False)
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print("codec (this process, random messages; us per message, best of 3):")
    print(f"  {'type':<44} {'bytes':>6} {'encode':>8} {'decode':>8} {'check':>8}")
    for t, r in results["codec"].items():
        print(f"  {t:<44} {r['bytes']:>6} {r['encode_us']:>8.1f} {r['decode_us']:>8.1f} {r['check_us']:>8.1f}")
    if not args.codec_only:
        for name, label in (("round_trip_node", "echo node (mmpc runtime)"), ("round_trip_raw_zenoh", "raw zenoh echo"),
                            ("round_trip_raw_work", f"raw zenoh echo, {WORK_AFTER_PUT_S * 1e3:g} ms of work after its put"),
                            ("round_trip_raw_work_hand_off", "the same with the hand-off")):
            r = results[name]
            print(f"round trip, Command, this process <-> router <-> {label}, {r['n']} pings: "
                  f"median {r['median_us']:.0f} us, p90 {r['p90_us']:.0f} us, p99 {r['p99_us']:.0f} us, "
                  f"max {r['max_us']:.0f} us")
        for name, label in (("throughput_wake", "woken per arrival"), ("throughput_batch", "wake=False, batches")):
            r = results[name]
            print(f"throughput, Command, back to back into an echo node ({label}): {r['receive_rate_msg_s']:.0f} msg/s "
                  f"received ({r['received']} of {r['messages']}, lost {r['lost']}, out of order {r['out_of_order']}); "
                  f"put rate {r['send_rate_msg_s']:.0f} msg/s")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "--raw-echo":
        raw_echo(sys.argv[2], sys.argv[3], float(sys.argv[4]), sys.argv[5] == "1")
        sys.exit(0)
    p = argparse.ArgumentParser(prog="mmpc bench --transport")
    add_arguments(p)
    sys.exit(run(p.parse_args()))
