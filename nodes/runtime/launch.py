"""``mmpc launch FILE.yaml``: start the router and the nodes of a launch file, supervise, stop cleanly.

    mmpc launch launch_configs/scenario1.yaml [--duration 60] [--set seed=3] [--print-graph] [--check]

The file is validated first (one-line error, exit 2). Then: the router (unless
``router.mode: external``), then each node as ``mmpc node`` in its own process (file order,
honouring ``after``), every output line prefixed ``[name]``. The run ends when a required
node ends (exit 0 if it ended with 0), ``--duration`` / ``duration_s`` passes (counted from
when every node is up, so that start-up under load does not eat the run), a node
publishes a ``stop_on_event`` event, or on Ctrl-C / SIGTERM. Stopping: SIGINT to every node,
SIGTERM after ``shutdown.sigint_timeout_s``, SIGKILL after ``shutdown.sigterm_timeout_s``
(a second Ctrl-C skips the wait), then the router.

Exit code: 0 when every required node ended cleanly; 1 when a required node failed (non-zero
exit after its restarts, death from a signal it was not sent, or it had to be killed); 2 for
an invalid launch file. A node that dies from the launcher's own SIGINT/SIGTERM at the stop
(e.g. caught in its interpreter's shutdown) was stopped as asked: "stopped by SIGINT", clean.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from typing import TYPE_CHECKING

from mmpc import config
from mmpc.errors import ConfigError
from mmpc.msgs import topics
from mmpc.runtime import registry
from mmpc.runtime.launch_file import LaunchPlan, load_launch_file, start_order
from mmpc.runtime.supervisor import ChildSpec, Supervisor, describe_exit
from mmpc.runtime.processes import mmpc_command, node_command, wait_for_port

if TYPE_CHECKING:
    import zenoh


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", help="launch file (YAML)")
    parser.add_argument("--duration", type=float, metavar="S", help="end the run after S seconds (wall clock)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a launch file key, e.g. seed=3 or nodes.plant.params.gui=true (repeatable)")
    parser.add_argument("--print-graph", action="store_true", help="print the nodes and topics, then exit")
    parser.add_argument("--check", action="store_true", help="validate the file and every node's parameters, then exit")


def run(args: argparse.Namespace) -> int:
    plan = load_launch_file(args.file, overrides=config.parse_set(args.set) if args.set else None)
    if args.duration is not None:
        if not args.duration > 0:
            raise ConfigError(f"--duration: expected a duration > 0 s, got {args.duration}")
        plan.spec.duration_s = args.duration
    if args.print_graph:
        print(graph_text(plan))
        return 0
    registry.check_graph()  # every launch: the nodes' declared topics are the table's
    if args.check:  # the file, every node's parameters and the shared settings (load_launch_file), and the graph
        print(f"{plan.path}: OK ({len(plan.nodes)} nodes: {', '.join(n.name for n in plan.nodes)}; shared settings "
              f"agree; the nodes' declared topics match msgs/topics.py)")
        return 0
    return Launcher(plan).run()


def graph_text(plan: LaunchPlan) -> str:
    s = plan.spec
    lines = [f"launch file {plan.path}" + (f" (includes {', '.join(str(p.name) for p in plan.files[:-1])})"
                                           if len(plan.files) > 1 else "")]
    if s.description:
        lines.append(f"  {s.description}")
    scenario = "none" if plan.scenario is None else (f"{plan.scenario['id']}" if plan.scenario.get("id") else "inline")
    stop = ", ".join(plan.stop_events) or "none"
    lines.append(f"robot {s.robot}, timing {s.timing}, seed {s.seed}, scenario {scenario}, "
                 f"duration {'unlimited' if s.duration_s is None else f'{s.duration_s:g} s'}, stop on event: {stop}")
    lines.append(f"router: {'mmpc router on' if s.router.mode == 'start' else 'external at'} {s.router.endpoint}")
    if plan.obstacles:
        lines.append("obstacles (world frame, to the plant and the planner): "
                     + ", ".join(f"{o.name} ({o.kind} at {list(o.center_world_m)} m)" for o in plan.obstacles))
    lines.append("nodes (start order):")
    width = max(len(n.name) for n in plan.nodes)
    for n in start_order(plan):
        e = n.entry
        policy = "never" if e.restart == "never" else f"on-failure (max {e.max_restarts}, backoff {e.restart_backoff_s:g} s)"
        after = f", after {', '.join(e.after)}" if e.after else ""
        own = ""  # several robots: the node's robot and scenario when not the file's
        if e.robot is not None and e.robot != s.robot:
            own += f", robot {e.robot}"
        if e.scenario is not None and n.scenario is not None:
            own += f", scenario {n.scenario.get('id') or 'inline'}"
        lines.append(f"  {n.name:<{width}}  type {n.kind}, {'required' if e.required else 'optional'}, "
                     f"restart {policy}{after}{own}")
    kinds = {n.kind for n in plan.nodes}
    keys = (f"keys mmpc/{s.robot}/<name>" if s.wire == "mmpc" else
            f"wire ros2: keys {s.ros_domain_id}/{s.robot}/<name>/<type>/<hash>, ROS 2 topics /{s.robot}/<name>")
    lines.append(f"topics ({keys}; * = a node of this graph):")
    width = max(len(t.name) for t in topics.TOPICS.values()) + 1
    for t in topics.TOPICS.values():
        everyone = t.publisher in ("any", "every node")
        if not (everyone or t.publisher in kinds or kinds & set(t.subscribers)):
            continue
        mark = lambda k: f"{k}*" if k in kinds else k  # noqa: E731
        pubs = t.publisher if everyone else mark(t.publisher)
        lines.append(f"  /{t.name:<{width}} {t.type:<44} {pubs} -> {', '.join(mark(k) for k in t.subscribers)}")
    return "\n".join(lines)


class Launcher:
    """One run of a launch plan."""

    def __init__(self, plan: LaunchPlan, out=None) -> None:
        self.plan = plan
        self.sup = Supervisor(out)
        self.log = self.sup.log
        self.stop_reason: str | None = None
        self.exit_code = 0
        self._signals = 0
        self._hurry = threading.Event()
        self.session: zenoh.Session | None = None

    # ---------------------------------------------------------------- signals
    def _on_signal(self, signum, frame) -> None:
        self._signals += 1
        if self._signals == 1:
            self.stop_reason = self.stop_reason or f"{signal.Signals(signum).name} received"
        self._hurry.set()

    # ---------------------------------------------------------------- run
    def run(self) -> int:
        previous = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return self._run()
        finally:
            for s, h in previous.items():
                signal.signal(s, h)

    def _run(self) -> int:
        spec = self.plan.spec
        endpoint = spec.router.endpoint
        if spec.router.mode == "start":
            self.sup.add(ChildSpec("router", mmpc_command("router", "--listen", endpoint, *self._zenoh_args("router")),
                                   required=True))
            self.sup.start("router")
            host, port = _host_port(endpoint)
            if port is not None and not wait_for_port(host, port, spec.router.ready_timeout_s,
                                                      lambda: self.sup.children["router"].process.poll() is None):
                self.log(f"the router did not come up on {endpoint}")
                self.sup.stop(["router"])
                return 1
        try:
            try:
                self._open_session(endpoint)
            except ConnectionError as exc:
                self.log(str(exc))
                self.exit_code, self.stop_reason = 1, "no router"
                return self._summary()
            self._supervise(endpoint)
        finally:
            nodes = [c.name for c in self.sup.children.values() if c.name != "router"]
            if nodes:
                self.log(f"stopping ({self.stop_reason or 'done'})")
            sd = spec.shutdown
            self.sup.stop(nodes, sigint_timeout_s=sd.sigint_timeout_s, sigterm_timeout_s=sd.sigterm_timeout_s,
                          hurry=self._hurry)
            if self.session is not None:
                self.session.close()
            if "router" in self.sup.children:
                self.sup.stop(["router"], sigint_timeout_s=sd.sigint_timeout_s, sigterm_timeout_s=sd.sigterm_timeout_s)
        return self._summary()

    def _open_session(self, endpoint: str) -> None:
        from mmpc.runtime.session import ZenohParams, open_session, session_params_from_args

        # like the nodes: MMPC_ZENOH_* from the environment (e.g. a TLS config), then the graph's endpoint
        secured = self._zenoh_args("operator")  # the launcher's own identity when the graph is secured
        params = session_params_from_args(ZenohParams(open_timeout_s=self.plan.spec.router.ready_timeout_s),
                                          connect=[endpoint], config_file=secured[1] if secured else None)
        self.session = open_session(params, should_stop=lambda: self._signals > 0)

    def _supervise(self, endpoint: str) -> None:
        import zenoh

        from mmpc.msgs.layout import Layout
        from mmpc.runtime.wire import Inbox

        spec = self.plan.spec
        robots = self.plan.robots  # one for most graphs; several robots: each its own keys
        events: dict[str, Inbox] = {r: Inbox(self.session, "events", r, depth=256, layout=Layout(spec.wire, r, spec.ros_domain_id))
                  for r in robots} if (self.session and self.plan.stop_events) else {}
        stopped: dict[str, str] = {}  # robot -> the stop event it published (several robots: every one must)
        tokens: list[zenoh.Subscriber] = []
        alive: set[str] = set()
        if self.session is not None:
            tokens = [self.session.liveliness().declare_subscriber(topics.node_token_key("*", r),
                                                                   zenoh.handlers.FifoChannel(256), history=True)
                      for r in robots]
        pending = start_order(self.plan)
        for n in pending:
            self.sup.add(ChildSpec(n.name, self._node_argv(n, endpoint), env=dict(n.entry.env), required=n.entry.required,
                                   restart=n.entry.restart, max_restarts=n.entry.max_restarts,
                                   restart_backoff_s=n.entry.restart_backoff_s))
        waiting_since = {n.name: time.monotonic() for n in pending}
        t_start = time.monotonic()
        t_up: float | None = None  # when every node was up: the duration counts from there (start-up excluded)
        while self.stop_reason is None:
            # liveliness: who is up
            for sub in tokens:
                while (sample := sub.try_recv()) is not None:
                    name = str(sample.key_expr).rsplit("/", 1)[-1]
                    if sample.kind == zenoh.SampleKind.PUT and name not in alive:
                        alive.add(name)
                        if name in self.sup.children:
                            self.log(f"{name} is up")
                    elif sample.kind == zenoh.SampleKind.DELETE:
                        alive.discard(name)
            # start what can start
            for n in list(pending):
                if all(a in alive for a in n.entry.after):
                    self.sup.start(n.name)
                    pending.remove(n)
                elif time.monotonic() - waiting_since[n.name] > n.entry.ready_timeout_s:
                    missing = [a for a in n.entry.after if a not in alive]
                    self.log(f"{n.name} not started: {', '.join(missing)} not up after {n.entry.ready_timeout_s:g} s")
                    self.exit_code = 1
                    self.stop_reason = f"{', '.join(missing)} did not come up"
                    return
            # exits and restarts
            for child in self.sup.poll():
                if child.name == "router":
                    self.log(f"the router {describe_exit(child.returncode)}")
                    self.exit_code, self.stop_reason = 1, "the router ended"
                    return
                if child.spec.required:
                    self.stop_reason = f"required node {child.name} {describe_exit(child.returncode)}"
                    if child.returncode != 0:
                        self.exit_code = 1
                    return
                self.log(f"{child.name} {describe_exit(child.returncode)} (optional: the run goes on)")
            nodes = [c for c in self.sup.children.values() if c.name != "router"]
            if not pending and all(c.state == "exited" for c in nodes):
                self.stop_reason = "every node ended"
                return
            # stop conditions
            for robot, inbox in events.items():
                while robot not in stopped and (rx := inbox.try_recv()) is not None:
                    word, _, detail = rx.msg.data.partition(" ")
                    if word in self.plan.stop_events:
                        stopped[robot] = f"event '{word}'" + (f" ({detail})" if detail else "")
                        if len(robots) > 1:
                            self.log(f"{robot}: {stopped[robot]}")
            if events and len(stopped) == len(events):  # several robots: once each has said its word
                self.stop_reason = stopped[robots[0]] if len(robots) == 1 else \
                    "every robot: " + "; ".join(f"{r} {stopped[r]}" for r in robots)
                return
            now = time.monotonic()
            if t_up is None and not pending and (
                    self.session is None or all(c.name in alive or c.state == "exited" for c in nodes)):
                t_up = now
            # a node that never comes up cannot stretch the run: then the clock runs from the launch,
            # with the nodes' start-up allowance (ready_timeout_s) added
            allowance_s = max([n.entry.ready_timeout_s for n in self.plan.nodes] + [0.0])
            t_ref = t_up if t_up is not None else t_start + allowance_s
            if spec.duration_s is not None and now - t_ref >= spec.duration_s:
                self.stop_reason = f"duration {spec.duration_s:g} s reached"
                return
            time.sleep(0.02)

    def _node_argv(self, n, endpoint: str) -> list[str]:
        spec = self.plan.spec
        params = dict(n.params)
        if n.kind == "logger" and not params.get("launch_config"):
            params["launch_config"] = str(self.plan.path.resolve())   # the run's graph goes into its log
        argv = node_command(n.kind, "--name", n.name, "--robot", n.robot, "--timing", spec.timing,
                            "--seed", str(spec.seed), "--connect", endpoint, "--params-json", json.dumps(params))
        if spec.wire != "mmpc":
            argv += ["--wire", spec.wire, "--ros-domain-id", str(spec.ros_domain_id)]
        if n.scenario is not None:
            argv += ["--scenario-json", json.dumps(n.scenario)]
        return argv + self._zenoh_args(n.entry.identity or n.kind) + list(n.entry.args)

    def _zenoh_args(self, identity: str) -> list[str]:
        """``--zenoh-config`` of ``identity`` when the graph has ``security`` (mmpc.runtime.security)."""
        sec = self.plan.spec.security
        if sec is None:
            return []
        from mmpc.runtime import security

        certs = security.resolve_certs_dir(sec.certs_dir, self.plan.path.parent)
        return ["--zenoh-config", security.config_file_for(certs, identity, self.plan.spec.robot)]

    def _summary(self) -> int:
        code = self.exit_code
        parts = []
        for c in self.sup.children.values():
            if c.name == "router":
                continue
            text = f"{c.name} {c.describe()}" + (" after SIGKILL" if c.killed else "")
            if c.restarts:
                text += f" ({c.restarts} restart{'s' if c.restarts > 1 else ''})"
            parts.append(text)
            if c.spec.required and c.failed:
                code = 1
        self.log(f"{self.stop_reason or 'done'}; " + ("; ".join(parts) or "no node started") + f"; exit code {code}")
        return code


def _host_port(endpoint: str) -> tuple[str, int | None]:
    """``tcp/127.0.0.1:7447`` -> ("127.0.0.1", 7447); (host, None) for what cannot be probed."""
    proto, _, addr = endpoint.partition("/")
    if proto not in ("tcp", "tls") or ":" not in addr:
        return addr, None
    host, _, port = addr.rpartition(":")
    try:
        return host.strip("[]"), int(port.split("#")[0])
    except ValueError:
        return host, None


if __name__ == "__main__":
    from mmpc.cli import main

    sys.exit(main(["launch", *sys.argv[1:]]))
