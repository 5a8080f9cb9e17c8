"""The node registry: node type name -> its class and its parameter schema.

Add a line here to make a node runnable as ``mmpc node <kind>`` and usable in launch files.
``params`` points at a light module (only the dataclass): the launcher validates every
node's parameters before it starts anything, without importing the node's heavy code.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass

from mmpc.errors import ConfigError


@dataclass(frozen=True)
class NodeSpec:
    kind: str
    entry: str  # "module:Class" of the Node subclass
    params: str  # "module:Class" of its parameter dataclass
    description: str


NODES: dict[str, NodeSpec] = {spec.kind: spec for spec in [
    NodeSpec("plant", "mmpc.plant.node:PlantNode", "mmpc.plant.params:PlantParams",
             "PyBullet simulation of the mobile manipulator"),
    NodeSpec("estimator", "mmpc.estimator.node:EstimatorNode", "mmpc.estimator.params:EstimatorParams",
             "base-pose EKF and forward kinematics"),
    NodeSpec("planner", "mmpc.planner.node:PlannerNode", "mmpc.planner.params:PlannerParams",
             "the NMPC in the loop"),
    NodeSpec("logger", "mmpc.logger.node:LoggerNode", "mmpc.logger.params:LoggerParams",
             "MCAP recorder of every topic"),
    NodeSpec("viewer", "mmpc.viewer.node:ViewerNode", "mmpc.viewer.params:ViewerParams",
             "the live stack on a Foxglove WebSocket (localhost)"),
    # test and benchmark nodes of the runtime
    NodeSpec("talker", "mmpc.runtime.testnodes:Talker", "mmpc.runtime.testnodes:TalkerParams",
             "publishes numbered Commands on bench/ping (tests, benchmarks)"),
    NodeSpec("echo", "mmpc.runtime.testnodes:Echo", "mmpc.runtime.testnodes:EchoParams",
             "receives bench/ping, checks order and loss, answers on bench/pong"),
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


def params_class(kind: str) -> type:
    """The parameter dataclass of node type ``kind``."""
    return _load(spec(kind).params, kind, "parameter schema")


def node_class(kind: str) -> type:
    """The Node subclass of node type ``kind``."""
    return _load(spec(kind).entry, kind, "node")
