"""``mmpc bench --estimator``: how long a joint state takes to become the planner's snapshot.

Two measurements on synthetic streams (a 100 Hz drive with 10 Hz fixes 0.1 s late, so every
fix makes the filter re-run ~10 steps):

1. **core** (in process, no zenoh): ``Estimator.on_joint_state`` (validation, EKF step,
   late-fix replays, FK) plus building and encoding the ``robot_state`` message, per sample.
2. **node** (the estimator as a real process, realtime timing, joint states paced at 100 Hz
   by this process through a router on 127.0.0.1):
   - *in node*: from the joint state's arrival (taken from its inbox) to the ``robot_state``
     put, as the node measures it (its diagnostics, the last 2000 samples);
   - *put to put*: the joint state's publication here to the robot_state's publication
     there (both attachments' wall timestamps, same machine): one hop through the router,
     the node's queueing and its processing;
   - *round trip*: the joint state's publication to the robot_state's arrival here.

Reported as median and 99th percentile, never asserted in tests.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from mmpc.model import frames

__all__ = ["add_arguments", "run", "bench_core", "bench_node"]

US = 1e-3  # ns -> us


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--samples", type=int, default=2000,
                        help="joint states per measurement (default 2000 = 20 s at 100 Hz)")
    parser.add_argument("--core-only", action="store_true", help="skip the measurement over zenoh")


def _streams(n_samples: int, seed: int = 0):
    from mmpc.estimator.synthetic import joint_states, simulate_drive
    from mmpc.model.robot import cached_robot

    robot = cached_robot("paper")
    drive = simulate_drive(robot.H, duration_s=n_samples / 100.0, seed=seed, fix_latency_s=0.1)
    return robot, drive, joint_states(drive, robot.arm_joint_names, robot.wheel_joint_names)


def _stats(values_us) -> dict[str, float]:
    v = np.asarray(values_us, float)
    return {"median_us": float(np.median(v)), "p99_us": float(np.percentile(v, 99)), "n": int(v.size)}


def bench_core(n_samples: int) -> dict[str, dict[str, float]]:
    """Per-sample processing time in process, us."""
    from mmpc.estimator import messages
    from mmpc.estimator.core import Estimator
    from mmpc.model.pose import quat_from_rot, rot_z
    from mmpc.msgs import codec

    robot, drive, samples = _streams(n_samples)
    by_stamp = {s.stamp_ns: s for s in samples}
    est = Estimator(robot)
    step: list[float] = []
    step_fix: list[float] = []
    fused_since = False
    for kind, s in drive.events():
        if kind == "fix":
            est.on_fix(s.stamp_ns, [s.z[0], s.z[1], 0.0], quat_from_rot(rot_z(s.z[2])), frame_id=frames.ODOM_FRAME)
            fused_since = True
            continue
        j = by_stamp[s.stamp_ns]
        t0 = time.perf_counter_ns()
        snap = est.on_joint_state(j.stamp_ns, j.names, j.position, j.velocity)
        if snap is not None:
            codec.encode(messages.robot_state(snap))
        dt = (time.perf_counter_ns() - t0) * US
        (step_fix if fused_since else step).append(dt)
        fused_since = False
    return {"joint state -> encoded robot_state": _stats(step + step_fix)}


def bench_node(n_samples: int) -> dict[str, dict[str, float]]:
    """The node as a process; latencies in us."""
    from mmpc.msgs import codec
    from mmpc.runtime.testing import RouterProcess, TestSession, diagnostics_values, start_node_process

    robot, drive, samples = _streams(n_samples, seed=1)
    router = RouterProcess.start()
    node = None
    try:
        with TestSession(router.endpoint, "bench") as session:
            node = start_node_process("estimator", endpoint=router.endpoint, robot="bench", timing="realtime")
            node.wait_ready(session, 60.0)
            inbox = session.subscribe("robot_state")
            session.subscribe("diagnostics")
            fix_at = {f.arrival_ns: f for f in drive.fixes}
            put_ns: dict[int, int] = {}
            put_to_put, round_trip = [], []
            t0 = time.time_ns() + 200_000_000
            offset = t0 - samples[0].stamp_ns          # stamps on the wall clock (realtime timing)

            def pull():
                while (rx := inbox.try_recv()) is not None:
                    stamp = codec.time_to_ns(rx.msg.header.stamp)
                    if stamp in put_ns:
                        put_to_put.append((rx.source_timestamp_ns - put_ns[stamp]) * US)
                        round_trip.append((rx.receive_ns - put_ns[stamp]) * US)

            for j in samples:
                stamp = j.stamp_ns + offset
                while time.time_ns() < stamp:
                    pull()
                    time.sleep(0.0002)
                f = fix_at.get(j.stamp_ns)
                if f is not None:
                    session.publish("base_pose_fix", _fix_msg(f.stamp_ns + offset, f.z, robot.base_height_m))
                att = session.publish("joint_states", _js_msg(stamp, j))
                put_ns[stamp] = att.source_timestamp_ns
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline and len(round_trip) < len(samples) - 20:
                pull()
                time.sleep(0.001)
            time.sleep(1.2)                           # one more diagnostics period: the figures of the whole run
            values = {}
            for rx in session.subscribe("diagnostics").drain():
                for st in rx.msg.status:
                    if st.name == "estimator: estimator" and "joint_state_to_robot_state_us_p50" in diagnostics_values(st):
                        values = diagnostics_values(st)
            if not values:
                raise RuntimeError("the estimator node published no latency figures on diagnostics")
    finally:
        if node is not None:
            node.stop()
        router.stop()
    return {
        "in node (arrival -> robot_state put)": {"median_us": float(values["joint_state_to_robot_state_us_p50"]),
                                                 "p99_us": float(values["joint_state_to_robot_state_us_p99"]),
                                                 "n": min(2000, len(round_trip))},
        "put to put (one hop + node)": _stats(put_to_put),
        "round trip (two hops + node)": _stats(round_trip),
    }


def _js_msg(stamp_ns, j):
    from mmpc.msgs import codec

    return codec.new("sensor_msgs/msg/JointState", header=codec.header(stamp_ns, ""), name=list(j.names),
                     position=j.position, velocity=j.velocity, effort=np.zeros(len(j.names)))


def _fix_msg(stamp_ns, z, z_m):
    from mmpc.model.pose import quat_from_rot, rot_z
    from mmpc.msgs import codec

    q = quat_from_rot(rot_z(z[2]))
    cov = np.zeros((6, 6))
    cov[0, 0] = cov[1, 1] = 0.01 ** 2
    cov[5, 5] = np.radians(0.5) ** 2
    return codec.new("geometry_msgs/msg/PoseWithCovarianceStamped", header=codec.header(stamp_ns, frames.ODOM_FRAME),
                     pose=codec.new("geometry_msgs/msg/PoseWithCovariance",
                                    pose=codec.new("geometry_msgs/msg/Pose",
                                                   position=codec.new("geometry_msgs/msg/Point",
                                                                      x=float(z[0]), y=float(z[1]), z=z_m),
                                                   orientation=codec.new("geometry_msgs/msg/Quaternion",
                                                                         x=q[0], y=q[1], z=q[2], w=q[3])),
                                    covariance=cov.reshape(36)))


def _print(title: str, results: dict[str, dict[str, float]]) -> None:
    print(title)
    for name, s in results.items():
        print(f"  {name:40s} median {s['median_us']:8.0f} us   p99 {s['p99_us']:8.0f} us   (n={s['n']})")


def run(args: argparse.Namespace) -> int:
    n = max(100, int(args.samples))
    _print(f"estimator core, {n} joint states (100 Hz, fixes 10 Hz, 0.1 s late):", bench_core(n))
    if not args.core_only:
        _print(f"estimator node, {n} joint states paced at 100 Hz over zenoh (127.0.0.1):", bench_node(n))
    return 0
