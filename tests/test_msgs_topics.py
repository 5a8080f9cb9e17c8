"""The topic table: every type is known to the codec, keys are well formed, README in sync, and the
graph it describes is what the node types declare (mmpc.runtime.registry) and use (their code)."""
import dataclasses
import re

import pytest

from mmpc.errors import ConfigError
from mmpc.msgs import codec, readme, topics
from mmpc.runtime import registry


def test_every_topic_type_is_known():
    for t in topics.TOPICS.values():
        assert codec.known(t.type), t.name


def test_required_topics_and_types():
    expected = {
        "clock": "rosgraph_msgs/msg/Clock", "robot_description": "std_msgs/msg/String",
        "joint_states": "sensor_msgs/msg/JointState",
        "base_pose_fix": "geometry_msgs/msg/PoseWithCovarianceStamped",
        "ground_truth/base_pose": "geometry_msgs/msg/PoseStamped",
        "ground_truth/ee_pose": "geometry_msgs/msg/PoseStamped", "odom": "nav_msgs/msg/Odometry",
        "ee_pose": "geometry_msgs/msg/PoseStamped", "robot_state": "mmpc_msgs/msg/RobotState",
        "tf": "tf2_msgs/msg/TFMessage", "tf_static": "tf2_msgs/msg/TFMessage",
        "reference": "geometry_msgs/msg/PoseStamped", "cmd": "mmpc_msgs/msg/Command",
        "solver_stats": "mmpc_msgs/msg/SolverStats", "predicted_path": "nav_msgs/msg/Path",
        "events": "std_msgs/msg/String", "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    }
    for name, typename in expected.items():
        assert topics.topic(name).type == typename


def test_keys():
    t = topics.topic("ground_truth/ee_pose")
    assert t.key() == "mmpc/mm0/ground_truth/ee_pose" and t.key("r2") == "mmpc/r2/ground_truth/ee_pose"
    assert t.ros_name == "/ground_truth/ee_pose"
    assert topics.split_key("mmpc/r2/ground_truth/ee_pose") == ("r2", "ground_truth/ee_pose")
    assert topics.node_token_key("plant", "r2") == "mmpc/r2/@node/plant"
    assert topics.robot_prefix("r2") == "mmpc/r2/**"
    with pytest.raises(ValueError):
        topics.split_key("other/r2/cmd")
    for bad in ("", "a/b", "a*", "r 2"):
        with pytest.raises(ConfigError, match="robot name"):
            topics.key("cmd", bad)


def test_unknown_topic_lists_the_known_ones():
    with pytest.raises(ConfigError, match="unknown topic 'cmds'.*cmd"):
        topics.topic("cmds")


def test_names_are_valid_key_chunks():
    import zenoh
    for t in topics.TOPICS.values():
        assert str(zenoh.KeyExpr(t.key())) == t.key(), f"{t.name}: not a canonical key expression"
        assert "*" not in t.name and not t.name.startswith("/") and not t.name.endswith("/")


def test_readme_table_is_in_sync():
    text = readme.README.read_text()
    assert readme.render(text) == text, "msgs/README.md is out of date: run `python -m mmpc.msgs.readme`"


def test_the_nodes_declared_topics_are_the_tables():
    assert registry.graph_problems() == []
    registry.check_graph()  # what `mmpc launch` runs


def test_a_table_that_leaves_out_a_subscriber_is_caught(monkeypatch):
    row = topics.TOPICS["robot_description"]
    monkeypatch.setitem(topics.TOPICS, "robot_description", dataclasses.replace(row, subscribers=("logger",)))
    problems = registry.graph_problems()
    assert len(problems) == 1 and "'robot_description'" in problems[0] and "['estimator']" in problems[0]
    with pytest.raises(ConfigError, match="robot_description"):
        registry.check_graph()


_USES = re.compile(r"self\.(publish|subscribe)\(\s*\"([^\"]+)\"")


@pytest.mark.parametrize("kind", [k for k in registry.NODES if registry.ALL_TOPICS not in registry.NODES[k].subscribes])
def test_each_node_type_uses_exactly_the_topics_it_declares(kind):
    """Read from the node's source (no process): every literal publish/subscribe is declared, and
    every declaration is used (the runtime also refuses an undeclared one: Node._check_declared)."""
    import inspect

    spec = registry.NODES[kind]
    source = inspect.getsource(registry.node_class(kind))
    used = {"publish": set(), "subscribe": set()}
    for verb, name in _USES.findall(source):
        used[verb].add(name)
    assert used["publish"] == set(spec.publishes), kind
    assert used["subscribe"] == set(spec.subscribes) - {"clock"}, kind  # clock: the runtime's, in lockstep
