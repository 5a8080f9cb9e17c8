"""The estimator node: the thin shell around ``mmpc.estimator.core.Estimator``.

    mmpc node estimator [--timing lockstep] [--set variant=paper] [--set noise.fix_position_std_m=0.02]

Inputs: ``joint_states`` (every sample, in order: a blocking FIFO), ``base_pose_fix``
(pulled by the joint-state handler) and ``robot_description`` (checked against the URDF of
``variant``: status ``<instance>: model``). Outputs at every valid joint state, all stamped with
that joint state's stamp: ``robot_state`` first (the planner's input), then ``odom``,
``ee_pose`` and ``tf``; ``tf_static`` once (latched). Diagnostics ``<instance>: estimator``
(WARN while starting, ERROR while stale); events ``stale <reasons>`` and ``fresh`` when the
state, once published, stops and resumes, ``reset <why>`` when the joint states' time base
jumped back and the filter restarted. Joint states and fixes stamped more than
``max_future_s`` ahead of the node's clock are refused by the runtime (``stamp_future``).

Which fixes a snapshot includes: those the plant published before the joint state (by the
attachments' source timestamps, the publisher's wall clock), whatever the batching of this
loop, so that lockstep runs are reproducible. A publisher of both streams should therefore
put the fixes of an instant before its joint state (the plant does): the first snapshot
comes with the first joint state published after the first fix.
"""
from __future__ import annotations

import collections

import numpy as np

from mmpc.estimator import messages
from mmpc.estimator.core import Estimator
from mmpc.estimator.params import EstimatorParams
from mmpc.model.robot import RobotModel
from mmpc.runtime import diagnostics as diag
from mmpc.runtime.inputs import Received
from mmpc.runtime.node import Node

__all__ = ["EstimatorNode"]

_LEVELS = {"OK": diag.OK, "WARN": diag.WARN, "ERROR": diag.ERROR}
_LATENCY_WINDOW = 2000          # snapshots kept for the latency figures in diagnostics
_MAX_PENDING_FIXES = 200        # fixes held while no joint state comes (20 s at 10 Hz)


class EstimatorNode(Node):
    kind = "estimator"
    Params = EstimatorParams

    def setup(self) -> None:
        p: EstimatorParams = self.params
        self.model = RobotModel.load(p.variant)
        self.core = Estimator(self.model, p)
        self.tree = messages.JointTree(self.model)
        # outputs: robot_state first, it is on the control path
        self.out_state = self.publish("robot_state")
        self.out_odom = self.publish("odom")
        self.out_ee = self.publish("ee_pose")
        self.out_tf = self.publish("tf") if p.publish_tf else None
        self.out_tf_static = self.publish("tf_static")
        # inputs: fixes may come out of order (the EKF sorts them): no stamp-order check. Both
        # refuse stamps ahead of the clock (stamp_future) so that none enters the per-publisher
        # stamp memory; the core checks the same again (it is also used without the runtime).
        self.fixes = self.subscribe("base_pose_fix", depth=64, check_stamps=False, wake=False,
                                    max_future_s=p.max_future_s)
        self.subscribe("joint_states", depth=512, overflow="block", on_message=self.on_joint_state,
                       max_future_s=p.max_future_s)
        self.subscribe("robot_description", depth=2, on_message=self.on_robot_description)
        self.every(p.stale_check_period_s, self.on_tick)
        self.every(self.ctx.diagnostics_period_s, self.on_report, wall=True)
        self._pending_fixes: collections.deque[Received] = collections.deque(maxlen=_MAX_PENDING_FIXES)
        self._latency_ns: collections.deque[int] = collections.deque(maxlen=_LATENCY_WINDOW)

    def on_start(self) -> None:
        self.out_tf_static.put(messages.tf_static(self.tree, self.now_ns() or 0))
        self.on_report(0)

    # ------------------------------------------------------------------ inputs
    def on_joint_state(self, rx: Received) -> None:
        self._fuse_fixes_published_before(rx.source_timestamp_ns)
        now = self.now_ns()
        snap = self.core.on_joint_state(*messages.joint_state_fields(rx.msg), received_ns=now, source=rx.gid)
        if snap is not None:
            sent = self.out_state.put(messages.robot_state(snap), hand_off=True)  # the control path first
            self._latency_ns.append(sent.source_timestamp_ns - rx.receive_ns)
            self.out_odom.put(messages.odometry(snap, self.model.base_height_m))
            self.out_ee.put(messages.ee_pose(snap))
            if self.out_tf is not None:
                self.out_tf.put(messages.tf_dynamic(snap, self.tree))
        self._after_input()

    def on_robot_description(self, rx: Received) -> None:
        """The URDF the plant simulates must be the one this node's FK reads (``variant``)."""
        if rx.msg.data == self.model.urdf_text:
            self.report("model", diag.OK, f"robot_description matches {self.model.urdf_path.name}")
        else:
            self.report("model", diag.ERROR, f"robot_description differs from {self.model.urdf_path.name} "
                        f"(variant '{self.params.variant}'): set the estimator's variant to the plant's")

    def _fuse_fixes_published_before(self, source_timestamp_ns: int) -> None:
        self._pending_fixes.extend(self.fixes.drain())
        keep: collections.deque[Received] = collections.deque(maxlen=_MAX_PENDING_FIXES)
        for fx in self._pending_fixes:
            if fx.source_timestamp_ns <= source_timestamp_ns:
                self.core.on_fix(**messages.fix_fields(fx.msg), now_ns=self.now_ns())
            else:
                keep.append(fx)
        self._pending_fixes = keep

    def on_tick(self, now_ns: int) -> None:
        self._pending_fixes.extend(self.fixes.drain())
        self.core.check_stale(now_ns)
        self._after_input()

    # ------------------------------------------------------------------ reporting
    def _after_input(self) -> None:
        for kind, detail in self.core.take_events():   # reset, stale, fresh
            self.emit_event(kind, detail)
        if self.core.report_due:     # the staleness changed, or a new problem: WARN at once
            self.on_report(0)

    def on_report(self, _now_ns: int) -> None:
        st = self.core.report()
        values = dict(st["values"])
        if self._latency_ns:
            lat = np.array(self._latency_ns) / 1e3
            values["joint_state_to_robot_state_us_p50"] = f"{np.percentile(lat, 50):.0f}"
            values["joint_state_to_robot_state_us_p99"] = f"{np.percentile(lat, 99):.0f}"
        values["pending_fixes"] = str(len(self._pending_fixes))
        self.report("estimator", _LEVELS[st["level"]], st["message"], values)
