"""The node registry: node type name -> its class and its parameter schema.

Add a line here to make a node runnable as ``mmpc node <kind>`` and usable in launch files.
``params`` points at a light module (only the dataclass): the launcher validates every
node's parameters before it starts anything, without importing the node's heavy code.
"""
from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mmpc.errors import ConfigError

if TYPE_CHECKING:
    from _typeshed import DataclassInstance


#: Every node publishes these (the runtime's own: ``Node.emit_event``, ``Node.report``).
EVERY_NODE_PUBLISHES: tuple[str, ...] = ("events", "diagnostics")
#: A node that subscribes to every key of its robot (one wildcard subscription).
ALL_TOPICS = "*"


@dataclass(frozen=True)
class NodeSpec:
    """A node type: where its code and parameter schema are, and the topics it may use.

    ``publishes`` / ``subscribes``: the node's part of the graph, checked against the topic table
    (:func:`graph_problems`, ``mmpc launch --check``, tests/test_msgs_topics.py) and enforced at
    run time (``Node.publish`` / ``Node.subscribe`` refuse a topic not declared here). ``events``
    and ``diagnostics`` are every node's; ``clock`` is subscribed by the runtime in lockstep for
    nodes on the default clock and is declared by those whose logic reads it."""

    kind: str
    entry: str  # "module:Class" of the Node subclass
    params: str  # "module:Class" of its parameter dataclass
    description: str
    publishes: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()


NODES: dict[str, NodeSpec] = {spec.kind: spec for spec in [
    NodeSpec("plant", "mmpc.plant.node:PlantNode", "mmpc.plant.params:PlantParams",
             "PyBullet simulation of the mobile manipulator",
             publishes=("clock", "robot_description", "joint_states", "base_pose_fix", "ground_truth/base_pose",
                        "ground_truth/ee_pose"),
             subscribes=("cmd", "obstacles")),
    NodeSpec("estimator", "mmpc.estimator.node:EstimatorNode", "mmpc.estimator.params:EstimatorParams",
             "base-pose EKF and forward kinematics",
             publishes=("robot_state", "odom", "ee_pose", "tf", "tf_static"),
             subscribes=("clock", "joint_states", "base_pose_fix", "robot_description")),
    NodeSpec("planner", "mmpc.planner.node:PlannerNode", "mmpc.planner.params:PlannerParams",
             "the NMPC in the loop",
             publishes=("cmd", "solver_stats", "predicted_path", "goal/active", "obstacles/active",
                        "trajectory/active"),
             subscribes=("clock", "robot_state", "reference", "obstacles", "trajectory")),
    NodeSpec("logger", "mmpc.logger.node:LoggerNode", "mmpc.logger.params:LoggerParams",
             "MCAP recorder of every topic", subscribes=(ALL_TOPICS,)),
    NodeSpec("viewer", "mmpc.viewer.node:ViewerNode", "mmpc.viewer.params:ViewerParams",
             "the live stack on a Foxglove WebSocket (localhost)", subscribes=(ALL_TOPICS,)),
    # test and benchmark nodes of the runtime
    NodeSpec("talker", "mmpc.runtime.testnodes:Talker", "mmpc.runtime.testnodes:TalkerParams",
             "publishes numbered Commands on bench/ping (tests, benchmarks)", publishes=("bench/ping",)),
    NodeSpec("echo", "mmpc.runtime.testnodes:Echo", "mmpc.runtime.testnodes:EchoParams",
             "receives bench/ping, checks order and loss, answers on bench/pong",
             publishes=("bench/pong",), subscribes=("bench/ping",)),
    NodeSpec("misbehave", "mmpc.runtime.testnodes:Misbehave", "mmpc.runtime.testnodes:MisbehaveParams",
             "a node that can ignore signals, fail, print and emit events (launcher tests)"),
]}


def spec(kind: str) -> NodeSpec:
    try:
        return NODES[kind]
    except KeyError:
        raise ConfigError(f"unknown node type '{kind}' (expected one of: {', '.join(NODES)})") from None


def _load(ref: str, kind: str, what: str) -> type:
    module, _, name = ref.partition(":")
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            raise ConfigError(f"node type '{kind}' is not available yet: its {what} module {module} does not exist") from None
        raise
    try:
        return getattr(mod, name)
    except AttributeError:
        raise ConfigError(f"node type '{kind}': {module} has no {name} ({what})") from None


def params_class(kind: str) -> type[DataclassInstance]:
    """The parameter dataclass of node type ``kind``."""
    cls = _load(spec(kind).params, kind, "parameter schema")
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise ConfigError(f"node type '{kind}': {spec(kind).params} is not a dataclass (parameter schema)")
    return cls


def node_class(kind: str) -> type:
    """The Node subclass of node type ``kind``."""
    return _load(spec(kind).entry, kind, "node")


def graph_problems() -> list[str]:
    """Where the node types' declared topics and the topic table (``mmpc.msgs.topics``) disagree.

    A topic's ``publisher`` must be the one node type declaring it (or every node, for the
    runtime's own), and its ``subscribers`` that are node types exactly those declaring it
    (a node subscribing to every key is left out of the lists; the table's other names,
    e.g. ``viewers`` or ``launcher``, are not node types). One line a problem; [] if none."""
    from mmpc.msgs import topics

    problems = []
    for s in NODES.values():
        for name in (*s.publishes, *(t for t in s.subscribes if t != ALL_TOPICS)):
            if name not in topics.TOPICS:
                problems.append(f"node type '{s.kind}' declares '{name}', which is not in mmpc.msgs.topics")
    for t in topics.TOPICS.values():
        every = t.publisher in ("any", "every node")
        declared = {s.kind for s in NODES.values() if t.name in s.publishes}
        if every != (t.name in EVERY_NODE_PUBLISHES) or (declared and every):
            by = "every node" if t.name in EVERY_NODE_PUBLISHES else (", ".join(sorted(declared)) or "no node")
            problems.append(f"topic '{t.name}': publisher '{t.publisher}' in the table, but the runtime publishes it from {by}")
        elif not every and t.publisher in NODES and declared != {t.publisher}:
            problems.append(f"topic '{t.name}': the table says {t.publisher} publishes it, the node types declaring it "
                            f"are {sorted(declared) or 'none'}")
        elif not every and t.publisher not in NODES and declared:
            problems.append(f"topic '{t.name}': the table's publisher '{t.publisher}' is no node type, but "
                            f"{sorted(declared)} declare it")
        listed = {k for k in t.subscribers if k in NODES and ALL_TOPICS not in NODES[k].subscribes}
        subscribing = {s.kind for s in NODES.values() if t.name in s.subscribes}
        if listed != subscribing:
            problems.append(f"topic '{t.name}': the table's subscribers {sorted(listed)} (node types), declared by "
                            f"{sorted(subscribing)}")
    return problems


def check_graph() -> None:
    """ConfigError naming the first disagreement of :func:`graph_problems` (and how many there are)."""
    problems = graph_problems()
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ConfigError(f"msgs/topics.py vs mmpc.runtime.registry: {problems[0]}{more}")
