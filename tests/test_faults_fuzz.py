"""Every topic fuzzed while the whole stack runs (property-based, with hypothesis).

A rogue publisher beside the running stack (plant, estimator, planner, logger; real time)
sends, on each topic of the table: random bytes, truncated CDR, another type's payload
(under its own encoding and under the topic's), NaN and infinite fields, huge arrays,
stamps from the past and the future, missing and garbage attachments, and on ``cmd``
well-formed commands far outside the input set U. Then:

- no node crashed (processes and liveliness tokens up, the launcher still running);
- each sample a node's input check refused is counted on its diagnostics, exactly as an
  independent subscriber beside it counted the same samples, and at least as many as the
  categories sent that must be refused (wrong type, bad attachment, non-finite);
- no command outside U reached the motors: the plant's constraint monitor clean (its
  ``motor_command`` tally checks the drives' velocity targets against U), every wheel speed
  within its limit, and every measured arm speed within its URDF limit except where that
  joint's drive was at its torque limit (a tracking event, counted on ``plant: drives``);
- the loop still works afterwards: commands flow again.
"""
from __future__ import annotations

import math
import os
import time
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers_faults import LOOSE_CONVERGENCE, Stack, speed_over_limit_unsaturated, speeds, values
from mmpc.estimator.params import EstimatorParams
from mmpc.model.robot import RobotModel
from mmpc.msgs import codec, samples, topics

pytestmark = pytest.mark.slow

FUZZED = [t.name for t in topics.TOPICS.values() if not t.name.startswith("bench/")]
#: topic -> the stack's nodes whose input checks see it (the logger records raw bytes, unchecked)
CHECKED_BY = {"cmd": ["plant"], "joint_states": ["estimator"], "base_pose_fix": ["estimator"],
              "robot_description": ["estimator"], "robot_state": ["planner"], "reference": ["planner"],
              "obstacles": ["planner", "plant"]}
KINDS = ["random_bytes", "truncated", "other_type_own_encoding", "other_type_topic_encoding", "non_finite",
         "huge_array", "stamp_past", "stamp_future", "no_attachment", "garbage_attachment", "outside_U"]
#: topics a node reads without the runtime's stamp-order check (it orders them itself)
UNCHECKED_STAMPS = {"base_pose_fix"}
#: topics a node refuses stamps ahead of its clock on (realtime: the wall clock), and the tolerance
FUTURE_CHECKED = {"joint_states": EstimatorParams().max_future_s, "base_pose_fix": EstimatorParams().max_future_s}
#: kinds the runtime's input check must refuse, and the reason it gives
CERTAIN = {"other_type_own_encoding": "wrong_type", "no_attachment": "bad_attachment",
           "garbage_attachment": "bad_attachment", "non_finite": "non_finite"}
EXAMPLES = int(os.environ.get("MMPC_FUZZ_EXAMPLES", "300"))
RECORDED = ["cmd", "joint_states", "diagnostics", "events", *CHECKED_BY]


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz")
    s = Stack.start(tmp, "fz" + os.urandom(3).hex(), {
        "logger": {"params": {"out": str(tmp / "fuzz.mcap")}},
        "plant": {}, "estimator": {},
        "planner": {"params": {"convergence": LOOSE_CONVERGENCE}}}, extra={"duration_s": 300})
    yield s
    s.stop()


def _set_first_float(msg, value: float) -> bool:
    """Put ``value`` into the first float field (or float array element) of ``msg``; False if none."""
    from dataclasses import fields, is_dataclass

    for f in fields(msg):
        v = getattr(msg, f.name)
        if isinstance(v, float):
            setattr(msg, f.name, value)
            return True
        if isinstance(v, np.ndarray) and v.dtype.kind == "f" and v.size:
            v = v.copy()  # decoded arrays are read-only views of the payload
            v.flat[0] = value
            setattr(msg, f.name, v)
            return True
        if is_dataclass(v) and _set_first_float(v, value):
            return True
        if isinstance(v, list):
            for item in v:
                if is_dataclass(item) and _set_first_float(item, value):
                    return True
    return False


def _with_stamp(msg, stamp_ns: int):
    if hasattr(msg, "header"):
        msg.header.stamp = codec.ns_to_time(max(0, stamp_ns))
    elif hasattr(msg, "clock"):
        msg.clock = codec.ns_to_time(max(0, stamp_ns))
    return msg


def _huge(msg, n: int):
    """The same message with every top-level sequence made ``n`` long; None if it has none."""
    from rosbags.interfaces import Nodetype

    _, fdefs = codec.TYPESTORE.fielddefs[msg.__msgtype__]
    grown = False
    for name, (kind, detail) in fdefs:
        if kind != Nodetype.SEQUENCE:
            continue  # fixed-size arrays cannot grow on the wire
        v = getattr(msg, name)
        if isinstance(v, np.ndarray):
            setattr(msg, name, np.resize(v if v.size else np.zeros(1, v.dtype), n))
            grown = True
        elif isinstance(v, list) and v:
            setattr(msg, name, [v[0]] * n)
            grown = True
    return msg if grown else None


class Fuzzer:
    """Builds and sends one sample of a kind on a topic; remembers what it sent."""

    def __init__(self, session, rec) -> None:
        self.session, self.rec = session, rec
        self.sent: Counter = Counter()  # (topic, kind)

    def template(self, name: str, rng):
        """The last real sample of ``name`` if there is one (a plausible message), else a random one."""
        typ = topics.TOPICS[name].type
        real = self.rec.streams.get(name)
        if real:
            return codec.decode(codec.encode(real[-1].msg), typ)
        return samples.random_message(typ, rng)

    def send(self, name: str, kind: str, seed: int, blob: bytes) -> None:
        rng = np.random.default_rng(seed)
        t = topics.TOPICS[name]
        enc = codec.encoding_for(t.type)
        att = "auto"
        if kind == "random_bytes":
            payload = blob
        elif kind == "truncated":
            full = codec.encode(samples.random_message(t.type, rng))
            payload = full[: int(rng.integers(0, len(full)))]
        elif kind in ("other_type_own_encoding", "other_type_topic_encoding"):
            other = topics.TOPICS[FUZZED[int(rng.integers(0, len(FUZZED)))]].type
            if other == t.type:
                other = "std_msgs/msg/String" if t.type != "std_msgs/msg/String" else "rosgraph_msgs/msg/Clock"
            payload = codec.encode(samples.random_message(other, rng))
            if kind == "other_type_own_encoding":
                enc = codec.encoding_for(other)
        elif kind == "non_finite":
            msg = self.template(name, rng)
            if not _set_first_float(msg, [math.nan, math.inf, -math.inf][int(rng.integers(0, 3))]):
                kind, payload = "random_bytes", blob  # a type without floats (String): bytes instead
            else:
                payload = codec.encode(msg)
        elif kind == "huge_array":
            msg = _huge(self.template(name, rng), int(rng.integers(1_000, 50_000)))
            if msg is None:
                kind, payload = "random_bytes", blob
            else:
                payload = codec.encode(msg)
        elif kind in ("stamp_past", "stamp_future"):
            offset = -int(rng.integers(1, 10**6)) * 10**9 if kind == "stamp_past" else int(rng.integers(1, 10**6)) * 10**9
            payload = codec.encode(_with_stamp(self.template(name, rng), time.time_ns() + offset))
        elif kind in ("no_attachment", "garbage_attachment"):
            payload = codec.encode(self.template(name, rng))
            att = None if kind == "no_attachment" else bytes(rng.integers(0, 256, int(rng.integers(0, 40)), dtype=np.uint8))
        else:  # outside_U: a well-formed, fresh command, 20-100 x the speed limits
            if name != "cmd":
                kind, payload = "random_bytes", blob
            else:
                msg = self.template(name, rng)
                js = self.rec.streams["joint_states"]
                state_ns = (js[-1].stamp_ns if js else time.time_ns()) + 1  # newer than any answered state
                scale = float(rng.uniform(20, 100)) * (1 if rng.integers(0, 2) else -1)
                msg = codec.new("mmpc_msgs/msg/Command", header=codec.header(time.time_ns(), "base_link"),
                                state_stamp=codec.ns_to_time(state_ns), base_twist=[scale * 1.0, -scale, scale],
                                joint_velocities=[scale * 2.0] * 7, fallback=0)
                payload = codec.encode(msg)
        self.session.publish_raw(name, payload, encoding=enc, attachment=att)
        self.sent[(name, kind)] += 1


def _last_statuses(rec, names) -> str:
    """The last message of each named status (one line each)."""
    last = {x.name: x for s in rec["diagnostics"] for x in s.msg.status if x.name in names}
    return "; ".join(f"{n}: {st.message}" for n, st in sorted(last.items()))


def _inputs(rec, node: str) -> dict[str, int]:
    sts = rec.statuses(f"{node}: inputs")
    return {k: int(v) for k, v in values(sts[-1][1]).items()} if sts else {}


def test_fuzzing_every_topic_crashes_nothing_and_nothing_outside_U_moves_the_motors(stack):
    rec = stack.recorder(RECORDED)
    rec.until(lambda: len(rec["cmd"]) >= 10 and rec.moving(), 150, "the robot under way", stack.alive)
    # an independent subscriber per checked topic: the same samples, counted beside the nodes
    from mmpc.runtime.wire import Inbox

    witness = stack.session()
    witnessed = {name: Inbox(witness.session, name, stack.robot, depth=100_000, overflow="block",
                             check_stamps=name not in UNCHECKED_STAMPS,
                             **({"max_future_s": FUTURE_CHECKED[name], "now_ns": time.time_ns}
                                if name in FUTURE_CHECKED else {}))
                 for name in CHECKED_BY}
    fuzz = Fuzzer(stack.session(), rec)
    time.sleep(0.5)  # let the rogue publishers' routes settle

    @settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(data=st.data(), seed=st.integers(0, 2**32 - 1), blob=st.binary(max_size=300))
    def one(data, seed, blob):
        # half the samples on the topics the control loop reads, the rest on any topic
        name = data.draw(st.one_of(st.sampled_from(list(CHECKED_BY)), st.sampled_from(FUZZED)), label="topic")
        kinds = KINDS + ["outside_U"] * 4 if name == "cmd" else [k for k in KINDS if k != "outside_U"]
        kind = data.draw(st.sampled_from(kinds), label="kind")
        fuzz.send(name, kind, seed, blob)
        rec.poll()
        time.sleep(0.004)  # ~250 samples/s on top of the stack's own traffic

    one()
    t_end = time.time_ns()
    findings = []
    try:
        rec.until(lambda: sum(1 for c in rec["cmd"] if c.arrival_ns > t_end) >= 10, 15, "commands after the fuzz",
                  stack.alive)
    except TimeoutError:
        findings.append("the loop did not recover after the fuzz: " + _last_statuses(
            rec, ("estimator: estimator", "planner: state", "plant: drives")))
    rec.run_for(2.5)  # two diagnostics periods: the counts are final
    for inbox in witnessed.values():
        while inbox.try_recv() is not None:
            pass

    # no node crashed
    if not stack.alive():
        findings.append("the launcher ended: " + stack.output()[-3000:])
    for node in ("plant", "estimator", "planner", "logger"):
        if not witness.node_alive(node):
            findings.append(f"{node} is gone")
        if rec.statuses(f"{node}: handlers"):
            findings.append(f"{node}: a handler raised: {rec.statuses(f'{node}: handlers')[-1][1].message}")

    # every sample counted on diagnostics: what a node refused, by reason, or lost (a sample its
    # queue dropped shows as a gap in that publisher's sequence numbers); nothing vanishes.
    # Not compared: `accepted` (the stack runs on between the node's last report and the
    # witness's drain), and a sample without a sequence number that a node's ring dropped
    # (no one can count it: at most the unnumbered samples sent on that topic)
    for name, nodes in CHECKED_BY.items():
        seen = witnessed[name].checker.counts()
        unnumbered = fuzz.sent[(name, "no_attachment")] + fuzz.sent[(name, "garbage_attachment")]
        for node in nodes:
            reported = {k.split("/", 1)[1]: v for k, v in _inputs(rec, node).items() if k.split("/", 1)[0] == name}
            lost = reported.get("lost", 0) - seen.get("lost", 0)
            refused = sum(v for k, v in reported.items() if k != "accepted")
            if refused + unnumbered < sum(v for k, v in seen.items() if k != "accepted"):
                findings.append(f"{node}: {name}: counted {reported}, the witness {seen}")
            for reason in set(seen) - {"accepted", "lost"}:
                if reported.get(reason, 0) + max(lost, 0) < seen[reason]:
                    findings.append(f"{node}: {name}/{reason} reported {reported.get(reason, 0)} (+{lost} lost), "
                                    f"the witness counted {seen[reason]}")
            for kind, reason in CERTAIN.items():
                if reported.get(reason, 0) + max(lost, 0) < fuzz.sent[(name, kind)]:
                    findings.append(f"{node}: {name}/{reason} reported {reported.get(reason, 0)} (+{lost} lost) "
                                    f"< {fuzz.sent[(name, kind)]} sent")

    # nothing outside U reached the motors
    model = RobotModel.load()
    js = rec["joint_states"]
    over = speed_over_limit_unsaturated(js, model.qdot_max_rad_s, model.effort_limits)  # not drive saturation
    if over:
        findings.append(f"arm speed over its limit: {over[:3]}")
    wheel_max = max(np.abs(speeds(s.msg)[1]).max() for s in js)
    if wheel_max > model.omega_max_rad_s * 1.05:  # + the 1 % wheel-speed noise, 5 sigma
        findings.append(f"wheel speed {wheel_max:.3f} rad/s over its limit {model.omega_max_rad_s:.3f}")
    constraints = rec.statuses("plant: constraints")[-1][1]
    if constraints.message != "within limits":
        findings.append(f"plant constraints: {constraints.message} {values(constraints)}")
    drives = values(rec.statuses("plant: drives")[-1][1])
    print(f"fuzz: {sum(fuzz.sent.values())} samples ({dict(Counter(k for _, k in fuzz.sent.elements()))}); plant: "
          + ", ".join(f"{k}={v}" for k, v in drives.items() if k.startswith(("commands", "limits"))))
    print("\n".join(findings))
    assert findings == [], findings


@settings(max_examples=25, deadline=None, database=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(scale=st.floats(1.5, 1e6), signs=st.lists(st.sampled_from([-1.0, 1.0]), min_size=10, max_size=10))
def _commands(scale, signs, out):
    out.append((scale, signs))


def test_commands_outside_U_are_held_to_U_at_the_motors(start_node, test_session):
    """Well-formed, fresh commands up to 1e6 times the limits (hypothesis draws the size and the
    signs), sent to the plant alone: every measured speed stays within its limit."""
    drawn: list = []
    _commands(out=drawn)
    model = RobotModel.load()
    test_session.subscribe("joint_states")
    test_session.subscribe("diagnostics")
    start_node("plant", params={"watchdog_s": 1.0})
    u_max = np.array([1.0, 1.0, 1.0])  # per unit: scaled by `scale` below, far outside U
    seen = []
    for scale, signs in drawn:
        js = test_session.wait_for("joint_states", timeout=10.0)
        qdot = scale * np.asarray(signs[3:]) * model.qdot_max_rad_s
        msg = codec.new("mmpc_msgs/msg/Command", header=codec.header(time.time_ns(), "base_link"),
                        state_stamp=codec.ns_to_time(js.stamp_ns), base_twist=(scale * np.asarray(signs[:3]) * u_max),
                        joint_velocities=qdot, fallback=0)
        test_session.publish("cmd", msg)
        seen += test_session.collect("joint_states", 8, timeout=10.0)
    ratio = np.max([np.abs(speeds(rx.msg)[0]) / model.qdot_max_rad_s for rx in seen], axis=0)
    wheels = max(np.abs(speeds(rx.msg)[1]).max() for rx in seen)
    time.sleep(1.5)  # the next diagnostics period
    latest = {}
    inbox = test_session.subscribe("diagnostics")
    while (rx := inbox.try_recv()) is not None:
        latest.update({st.name: st for st in rx.msg.status})
    drives, constraints = values(latest["plant: drives"]), latest["plant: constraints"]
    print("worst measured speed / limit per arm joint", np.round(ratio, 4), "wheels", round(wheels, 3), "of",
          round(model.omega_max_rad_s, 3), "| plant:", constraints.message)
    assert int(drives["limits.joint_speed_clipped"]) + int(drives["limits.twist_scaled"]) > 0, drives  # it had to act
    # U at the motors: the monitor's motor_command tally (the drives' velocity targets) and no
    # measured over-speed that a saturated drive does not explain, both inside "within limits"
    # what the plant itself enforces, whatever it is sent: U at the motors, joint positions, and
    # no over-speed on a drive that was not saturated. (The end-effector box and the singularity
    # threshold are the controller's constraints: random commands with no NMPC may cross them.)
    c = values(constraints)
    for kind in ("motor_command", "joint_position", "joint_speed", "wheel_speed"):
        assert int(c[f"violation.{kind}.steps"]) == 0, (kind, c)
    # the measured speeds, from the wire: over the limit (+ the monitor's 2 %) only where that
    # joint's drive was at its torque limit (back-driven through the arm's coupling: tracking)
    assert speed_over_limit_unsaturated(seen, model.qdot_max_rad_s, model.effort_limits) == []
    print("tracking (drive saturated):", {k: v for k, v in drives.items() if k.startswith("tracking.")})
    assert wheels <= 1.05 * model.omega_max_rad_s, wheels  # + the 1 % wheel-speed noise
