"""The plant node: the thin shell around ``PlantSim`` (physics) and the timing loops.

Declared in one place (``setup``):

- publishes ``clock``, ``robot_description`` (latched: once at start, and to every ``get``),
  ``joint_states``, ``base_pose_fix``, ``ground_truth/base_pose``, ``ground_truth/ee_pose``,
  ``diagnostics`` (by the runtime: statuses ``<instance>: drives`` and
  ``<instance>: constraints``, the latter with one KeyValue per pair of bodies that has been
  in contact, ``"base_link/wam_link3"`` -> worst depth in mm) and ``events`` (``watchdog`` when
  it trips: event and WARN status go out between the physics step at which it fired and the
  next one); in realtime the
  ``drives`` status carries ``state_to_command_arrival_us_p50/_p99``: the whole loop's latency,
  from a joint state's stamp to the arrival of the command answering it (wall clock);
- subscribes ``cmd`` (pulled by the timing loop, never in a callback) and ``obstacles`` (latched
  MarkerArray, :mod:`mmpc.msgs.obstacles`; handled between physics steps): a well-formed set
  clear of the robot's true configuration replaces the obstacle bodies
  (``PlantSim.set_obstacles``, event ``obstacles``), anything else is refused (event ``obstacles_rejected``, WARN
  on the ``<instance>: obstacles`` status) and the bodies in place are kept;
- parameters: :class:`mmpc.plant.params.PlantParams` (``mode`` and ``seed`` come from the
  launch file's ``timing`` and ``seed``).

The plant owns time: it sets its own clock to the simulation time it publishes, and runs
its own loop (realtime or lockstep, :mod:`mmpc.plant.timing`) instead of the runtime's,
calling the runtime's ``spin_once`` between steps for diagnostics and latched queries.

    mmpc node plant --timing lockstep --set scenario=3      # any `mmpc node` option
    python -m mmpc.plant.node --gui [mmpc node options]      # the same with the PyBullet GUI
"""
from __future__ import annotations

import collections
import dataclasses
import sys
import time

import numpy as np

from mmpc.errors import MessageError
from mmpc.model.scenarios import resolve_start
from mmpc.msgs import codec, topics
from mmpc.msgs import obstacles as obstacle_msgs
from mmpc.plant import wire
from mmpc.plant.core import InitialState, Outputs, PlantSim
from mmpc.plant.params import PlantParams
from mmpc.plant.timing import LoopStats, run_lockstep, run_realtime
from mmpc.runtime import diagnostics as diag
from mmpc.runtime.clock import Clock, ManualClock
from mmpc.runtime.node import Node

__all__ = ["PlantNode"]

STATUS_PERIOD_S = 0.2  # how often the plant refreshes its diagnostics values (wall time)


class PlantNode(Node):
    """The simulated robot on the wire."""

    kind = "plant"
    Params = PlantParams

    # ------------------------------------------------------------------ declarations
    def make_clock(self) -> Clock:
        self._clock = ManualClock()  # set to each published stamp: the plant's "now"
        return self._clock

    def setup(self) -> None:
        p: PlantParams = dataclasses.replace(self.params, mode=self.ctx.timing, seed=self.ctx.seed)
        self.sim_params = p
        self.sim = PlantSim(p, self._initial_state(p))
        self.lockstep = p.mode == "lockstep"
        self.epoch_ns = 0
        self.pub_clock = self.publish("clock")
        self.pub_description = self.publish("robot_description")
        self.pub_joints = self.publish("joint_states")
        self.pub_fix = self.publish("base_pose_fix")
        self.pub_base_truth = self.publish("ground_truth/base_pose")
        self.pub_ee_truth = self.publish("ground_truth/ee_pose")
        self.cmd_in = self.subscribe("cmd", depth=32)  # pulled by the timing loop
        self.obstacles_in = self.subscribe("obstacles", depth=4, on_message=self.on_obstacles)  # between steps
        self._alive: set[str] = set()
        self._liveliness = None
        if self.lockstep and p.lockstep_wait_for:
            import zenoh

            self._liveliness = self._session().liveliness().declare_subscriber(
                topics.node_token_key("*", self.robot), zenoh.handlers.FifoChannel(256), history=True)
        self.stats = LoopStats()
        # realtime: wall time from a joint state's stamp to the arrival of the command answering
        # it (the whole loop: estimator, planner, two hops each way), us, the recent ones
        self._loop_latency_us: collections.deque[float] = collections.deque(maxlen=2000)
        self._last_status = 0.0

    def _initial_state(self, p: PlantParams) -> InitialState:
        """The launch file's scenario, else the params' pose and q, else the params' scenario
        (:func:`mmpc.model.scenarios.resolve_start`, the one resolution)."""
        (x, y, yaw), q = resolve_start(self.ctx.scenario, p.initial_base_pose, p.initial_q, p.scenario, p.variant)
        return InitialState(x, y, yaw, q)

    def on_start(self) -> None:
        # the URDF the rest of the system models (base_link as root; the planar joints are
        # the simulator's means of moving it, not part of the robot)
        self.pub_description.put(codec.new("std_msgs/msg/String", data=self.sim.model.urdf_text))
        self.log(f"{self.name}: {self.sim_params.mode}, scenario start {self.sim.base_pose.round(4).tolist()}, "
                 f"dt {self.sim.dt_s:.6f} s, tau {self.sim_params.tau_s} s, seed {self.sim_params.seed}")

    def on_stop(self) -> None:
        self._refresh_status(force=True)
        self.sim.close()

    # ------------------------------------------------------------------ the loop (the plant owns time)
    def _loop(self) -> None:
        self._last_diag = time.monotonic()
        self._publish_diagnostics()
        io = _NodeIO(self)
        if self.lockstep:
            run_lockstep(self.sim, io, lambda: self.stopping, self.sim_params.stop_after_s, self.stats)
        else:
            self.epoch_ns = time.time_ns()
            run_realtime(self.sim, io, lambda: self.stopping, self.sim_params.stop_after_s, self.stats)
        if not self.stopping:
            self.emit_event("finished", f"t={self.sim.t_ns * 1e-9:.3f}s")
            self.request_stop(0)

    # ------------------------------------------------------------------ PlantIO for the loops
    def publish_outputs(self, out: Outputs) -> None:
        e = self.epoch_ns
        if out.joint_state is None and out.base_truth is None and not out.base_fixes:
            return
        self._clock.set(e + out.t_ns)
        self.pub_clock.put(wire.clock_msg(out.t_ns, e))
        for fix in out.base_fixes:  # an instant's fixes before its joint state (the estimator relies on it)
            self.pub_fix.put(wire.fix_msg(fix, e))
        if out.joint_state is not None:
            self.pub_joints.put(wire.joint_state_msg(out.joint_state, e), hand_off=True)  # before physics goes on
        if out.base_truth is not None:
            self.pub_base_truth.put(wire.pose_msg(out.base_truth, e))
            assert out.ee_truth is not None  # sampled with base_truth
            self.pub_ee_truth.put(wire.pose_msg(out.ee_truth, e))

    def receive_commands(self, timeout_s: float):
        first = self.wait_for(self.cmd_in, timeout_s)  # woken by the arrival; serves queries meanwhile
        if first is None:
            return []
        received = [first, *self.cmd_in.drain()]
        if not self.lockstep:  # stamps are wall-clock ns here
            self._loop_latency_us.extend((rx.receive_ns - codec.time_to_ns(rx.msg.state_stamp)) * 1e-3 for rx in received)
        return [wire.command_from_msg(rx.msg, self.epoch_ns) for rx in received]

    def answering_nodes_up(self) -> bool:
        if self._liveliness is None:
            return True
        import zenoh

        while (sample := self._liveliness.try_recv()) is not None:
            instance = str(sample.key_expr).rsplit("/", 1)[-1]
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(instance)
            else:
                self._alive.discard(instance)
        return set(self.sim_params.lockstep_wait_for) <= self._alive

    def between_steps(self) -> None:
        if self.sim.gate.events:
            # the watchdog fired in the step just taken: its event and WARN go out now, not at the
            # next status refresh (up to STATUS_PERIOD_S later) nor after the runtime's 0.1 s spacing
            self._refresh_status(force=True)
            self._publish_diagnostics()
        else:
            self._refresh_status()
        self.spin_once()

    def on_obstacles(self, rx) -> None:
        """A new obstacle set: replaces the bodies if it is well formed and clear of the robot."""
        try:
            new = obstacle_msgs.accept_markers(rx.msg, variant=self.sim_params.variant,
                                               base_pose=self.sim.base_pose, q=self.sim.arm_q)
        except MessageError as exc:
            self.log(f"{self.name}: obstacles refused: {exc}")
            self.emit_event("obstacles_rejected", f"{self.name}: {exc}; kept the bodies in place")
            self.report("obstacles", diag.WARN, f"refused a set, kept the bodies in place: {exc}")
            self._status_changed = True
            return
        self.sim.set_obstacles(new)
        self.emit_event("obstacles", f"{self.name}: {obstacle_msgs.describe(new)}")
        self.log(f"{self.name}: obstacles now {obstacle_msgs.describe(new)} (t={self.sim.t_ns * 1e-9:.3f}s)")
        self.report("obstacles", diag.OK, f"{obstacle_msgs.describe(new)} (from obstacles)")
        self._status_changed = True

    # ------------------------------------------------------------------ diagnostics
    def _refresh_status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_status < STATUS_PERIOD_S:
            return
        self._last_status = now
        st = self.sim.status()
        g = self.sim.gate
        for _kind, _t_ns in g.take_events():  # the watchdog fired (its only event)
            self.emit_event("watchdog", f"no valid command for {self.sim_params.watchdog_ns * 1e-9:.3f}s: motors stopped")
        new_rejections = sum(g.take_rejections().values())
        if g.watchdog_active:
            level, msg = diag.WARN, f"watchdog: no valid command for > {self.sim_params.watchdog_ns * 1e-9:.3f} s, motors stopped"
        elif new_rejections:
            reasons = ", ".join(f"{r} {n}" for r, n in sorted(g.rejected.items()))
            level, msg = diag.WARN, f"rejected {new_rejections} command(s) (totals: {reasons})"
        elif st["commands.none_yet"]:
            level, msg = diag.OK, "waiting for the first command (motors stopped)"
        else:
            level, msg = diag.OK, "following commands"
        drives = {k: v for k, v in st.items() if not k.startswith("violation.")}
        drives.update(self.stats.as_status())
        if g.last_trip_ns is not None:
            drives["watchdog.last_trip_s"] = f"{(self.epoch_ns + g.last_trip_ns) * 1e-9:.4f}"  # on the wire's time
        if self._loop_latency_us:
            a = np.fromiter(self._loop_latency_us, float)
            drives.update({"state_to_command_arrival_us_p50": f"{np.percentile(a, 50):.0f}",
                           "state_to_command_arrival_us_p99": f"{np.percentile(a, 99):.0f}"})
        self.report("drives", level, msg, drives)
        violations = {k: v for k, v in st.items() if k.startswith("violation.")}
        violated = sorted({k.split(".")[1] for k, v in violations.items() if k.endswith(".steps") and v})
        contacts = self.sim.contact_status()   # "a/b" -> worst depth mm, one KeyValue a pair
        violations.update(contacts)
        msg = f"violated: {', '.join(violated)}" if violated else "within limits"
        if contacts:
            msg += "; contact (worst mm): " + ", ".join(f"{pair} {mm:.1f}" for pair, mm in contacts.items())
        self.report("constraints", diag.WARN if violated else diag.OK, msg, violations)


class _NodeIO:
    """The node as the timing loops' ``PlantIO``."""

    def __init__(self, node: PlantNode) -> None:
        self.publish = node.publish_outputs
        self.receive = node.receive_commands
        self.ready = node.answering_nodes_up
        self.idle = node.between_steps


def main(argv: list[str] | None = None) -> int:
    """``python -m mmpc.plant.node [--gui] ...``: ``mmpc node plant ...`` (``--gui`` = ``--set gui=true``)."""
    from mmpc.cli import main as mmpc_main

    argv = list(sys.argv[1:] if argv is None else argv)
    if "--gui" in argv:
        argv.remove("--gui")
        argv += ["--set", "gui=true"]
    return mmpc_main(["node", "plant", *argv])


if __name__ == "__main__":
    sys.exit(main())
