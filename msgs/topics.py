"""The one topic table: every key the mmpc nodes publish, its type, publisher, rate and QoS.

A topic ``name`` (e.g. ``joint_states``, ``ground_truth/ee_pose``) lives on the zenoh key
``mmpc/<robot>/<name>`` (robot default ``mm0``) and on the ROS 2 topic ``/<name>``.
Everyone imports this module; ``msgs/README.md``'s table is generated from it
(``python -m mmpc.msgs.readme``) and a test checks they agree.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from mmpc.errors import ConfigError

#: First chunk of every key.
PREFIX = "mmpc"
#: Robot name used when none is configured.
DEFAULT_ROBOT = "mm0"
#: Liveliness token of a running node: ``mmpc/<robot>/@node/<instance>`` (``@node`` is a
#: verbatim chunk, so ``mmpc/<robot>/**`` subscriptions never match it).
NODE_TOKEN_CHUNK = "@node"


@dataclass(frozen=True)
class Topic:
    """One row of the table.

    ``congestion``: ``block`` = the publisher waits when the network queue is full (no loss on
    a healthy link), ``drop`` = the sample is dropped instead. ``express``: sent at once,
    not batched (lower latency for the control path). ``latched``: the publisher also
    answers a zenoh ``get`` on the key with its last sample (like ROS 2 transient-local
    durability), so late subscribers receive it.
    """

    name: str
    type: str
    publisher: str
    rate: str
    description: str
    subscribers: tuple[str, ...] = ("logger",)  # who listens: node types (checked against their declarations,
                                                # mmpc.runtime.registry.graph_problems) and others (viewers, launcher)
    congestion: Literal["block", "drop"] = "block"
    priority: Literal["real_time", "interactive_high", "data_high", "data", "data_low"] = "data"
    express: bool = False
    latched: bool = False

    def key(self, robot: str = DEFAULT_ROBOT) -> str:
        return key(self.name, robot)

    @property
    def ros_name(self) -> str:
        return "/" + self.name


_ROWS = [
    Topic("clock", "rosgraph_msgs/msg/Clock", "plant", "every physics publish",
          "simulation time; `now` of every node in lockstep mode",
          subscribers=("estimator", "planner", "logger"), priority="interactive_high", express=True),
    Topic("robot_description", "std_msgs/msg/String", "plant", "once + on request",
          "the URDF text the plant simulates (latched: `get` on the key returns it)",
          subscribers=("estimator", "logger", "viewers"), latched=True),
    Topic("joint_states", "sensor_msgs/msg/JointState", "plant", "80 Hz",
          "measured arm and wheel joints: position rad, velocity rad/s, effort N m",
          subscribers=("estimator", "logger"), priority="interactive_high", express=True),
    Topic("base_pose_fix", "geometry_msgs/msg/PoseWithCovarianceStamped", "plant", "10 Hz",
          "noisy absolute localization fix of base_link in odom, with its covariance",
          subscribers=("estimator", "logger"), priority="interactive_high", express=True),
    Topic("ground_truth/base_pose", "geometry_msgs/msg/PoseStamped", "plant", "80 Hz",
          "true pose of base_link in odom (evaluation only, never used by the controller)"),
    Topic("ground_truth/ee_pose", "geometry_msgs/msg/PoseStamped", "plant", "80 Hz",
          "true pose of ee_link in odom (evaluation only, never used by the controller)"),
    Topic("odom", "nav_msgs/msg/Odometry", "estimator", "joint-state rate",
          "estimated base pose (odom -> base_link) and twist, with covariances",
          subscribers=("logger", "viewers")),
    Topic("ee_pose", "geometry_msgs/msg/PoseStamped", "estimator", "joint-state rate",
          "estimated pose of ee_link in odom", subscribers=("logger", "viewers")),
    Topic("robot_state", "mmpc_msgs/msg/RobotState", "estimator", "joint-state rate",
          "the planner's state snapshot: base pose + covariance, q, qdot, end-effector pose",
          subscribers=("planner", "logger"), priority="interactive_high", express=True),
    Topic("tf", "tf2_msgs/msg/TFMessage", "estimator", "joint-state rate",
          "transforms odom -> base_link -> arm links, for viewers", subscribers=("logger", "viewers")),
    Topic("tf_static", "tf2_msgs/msg/TFMessage", "estimator", "once (latched)",
          "fixed transforms of the URDF, for viewers", subscribers=("logger", "viewers"), latched=True),
    Topic("reference", "geometry_msgs/msg/PoseStamped", "user / launcher", "on change",
          "a new goal pose of ee_link in odom for the running planner (e.g. `mmpc goal`; it starts from "
          "the launch file's; stamp on the graph's clock); latched; the planner answers on `events` "
          "(`goal ... goal=<n>` or `goal_rejected <reason>`) and `goal/active`",
          subscribers=("planner", "logger"), latched=True),
    Topic("goal/active", "geometry_msgs/msg/PoseStamped", "planner", "at start + on change",
          "the goal the planner pursues (its first, then each accepted `reference`), ee_link in odom; "
          "latched: a `get` returns the goal in force (its version: the `goal ... goal=<n>` event)",
          subscribers=("logger", "viewers", "`mmpc goal`"), latched=True),
    Topic("trajectory", "nav_msgs/msg/Path", "user / launcher", "on change",
          "an end-effector trajectory to track (issue 17): the waypoints of ee_link in odom, each pose stamped "
          "with its time on the graph's clock (a first stamp of 0: relative, from the planner's next instant); "
          "it replaces the goal, its last pose the goal once over (mmpc.msgs.trajectory); latched; the planner "
          "answers on `events` (`trajectory ... goal=<n>` or `trajectory_rejected <reason>`)",
          subscribers=("planner", "logger"), latched=True),
    Topic("trajectory/active", "nav_msgs/msg/Path", "planner", "when a trajectory starts",
          "the trajectory the planner tracks, sampled every 0.05 s with absolute stamps (what `mmpc report` "
          "judges the tracking against); latched", subscribers=("logger", "viewers", "`mmpc report`"), latched=True),
    Topic("obstacles", "visualization_msgs/msg/MarkerArray", "user / launcher", "on change",
          "a new obstacle set, e.g. from `mmpc obstacles FILE.yaml` (one CUBE, SPHERE or CYLINDER marker "
          "each, ns = name, frame odom; the whole set: it replaces the last, an empty array clears it; "
          "mmpc.msgs.obstacles); latched",
          subscribers=("planner", "plant", "logger"), latched=True),
    Topic("obstacles/active", "visualization_msgs/msg/MarkerArray", "planner", "at start + on change",
          "the obstacle set the planner avoids (the launch file's, then each accepted `obstacles`), "
          "for viewers; latched", subscribers=("logger", "viewers"), latched=True),
    Topic("cmd", "mmpc_msgs/msg/Command", "planner", "1/tau",
          "base twist and joint speeds for the next period, with the state stamp it answers",
          subscribers=("plant", "logger"), priority="interactive_high", express=True),
    Topic("solver_stats", "mmpc_msgs/msg/SolverStats", "planner", "1/tau",
          "status, iterations, solve time, cost, errors and fallback of each solve"),
    Topic("predicted_path", "nav_msgs/msg/Path", "planner", "1/tau",
          "predicted end-effector poses over the horizon, in odom, for viewers",
          subscribers=("logger", "viewers"), congestion="drop"),
    Topic("events", "std_msgs/msg/String", "any", "on event",
          "`<event> [detail]`, first word the event name (e.g. `converged`); "
          "the launcher's `stop_on_event` listens here", subscribers=("launcher", "logger")),
    Topic("diagnostics", "diagnostic_msgs/msg/DiagnosticArray", "every node", "1 Hz + on each problem",
          "one status per node: dropped inputs per topic and reason, losses, node health",
          subscribers=("logger", "viewers"), congestion="drop", priority="data_low"),
    Topic("bench/ping", "mmpc_msgs/msg/Command", "talker", "as sent",
          "test and benchmark traffic only (`mmpc bench --transport`)", subscribers=("echo",), express=True),
    Topic("bench/pong", "mmpc_msgs/msg/Command", "echo", "as received",
          "test and benchmark traffic only: each bench/ping sample sent back", subscribers=("bench",), express=True),
]

#: name -> Topic, in table order.
TOPICS: dict[str, Topic] = {t.name: t for t in _ROWS}


def topic(name: str) -> Topic:
    """The table's row for ``name``; raises :class:`ConfigError` naming the known topics."""
    try:
        return TOPICS[name]
    except KeyError:
        raise ConfigError(f"unknown topic '{name}' (expected one of: {', '.join(TOPICS)})") from None


def key(name: str, robot: str = DEFAULT_ROBOT) -> str:
    """zenoh key of topic ``name`` for ``robot``: ``mmpc/<robot>/<name>``."""
    check_robot_name(robot)
    return f"{PREFIX}/{robot}/{name}"


def robot_prefix(robot: str = DEFAULT_ROBOT) -> str:
    """Key expression matching every topic of ``robot``: ``mmpc/<robot>/**``."""
    check_robot_name(robot)
    return f"{PREFIX}/{robot}/**"


def node_token_key(instance: str, robot: str = DEFAULT_ROBOT) -> str:
    """Liveliness token key of a node instance: ``mmpc/<robot>/@node/<instance>``."""
    check_robot_name(robot)
    return f"{PREFIX}/{robot}/{NODE_TOKEN_CHUNK}/{instance}"


def split_key(key_expr: str) -> tuple[str, str]:
    """``(robot, name)`` of a key ``mmpc/<robot>/<name>``; raises ValueError otherwise."""
    parts = str(key_expr).split("/", 2)
    if len(parts) != 3 or parts[0] != PREFIX or not parts[1] or not parts[2]:
        raise ValueError(f"key '{key_expr}' is not of the form {PREFIX}/<robot>/<name>")
    return parts[1], parts[2]


def check_robot_name(robot: str) -> str:
    """A robot name is one key chunk: letters, digits, '_' or '-' (no '/', no wildcards)."""
    if not robot or not all(c.isalnum() or c in "_-" for c in robot):
        raise ConfigError(f"robot name '{robot}' is invalid (expected letters, digits, '_' or '-')")
    return robot
