"""ROS 2 conventions built from the topic table: type names and hashes, QoS, rmw_zenoh keys.

Pure (no zenoh, no session). What it follows, and where it was read:

- rmw_zenoh (ros2/rmw_zenoh, ``docs/design.md``, ``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``,
  ``qos.cpp``): data keys ``<domain_id>/<fully qualified name without the leading />/<dds type
  name>/<RIHS01 type hash>``, e.g. ``0/mm0/cmd/mmpc_msgs::msg::dds_::Command_/RIHS01_...``;
  liveliness tokens ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS>/<enclave>/<ns>/<node>
  [/<topic>/<type>/<hash>/<qos>]`` with every ``/`` of a name mangled to ``%``; the QoS as
  ``qos_to_keyexpr`` writes it (fields equal to rmw_zenoh's defaults left empty).
- REP-2011 / rosidl (via ``rosbags``' ``hash_rihs01``): the RIHS01 type hash.
- rosbag2 (ros2/rosbag2, ``rosbag2_storage/src/rosbag2_storage/qos.cpp``,
  ``include/rosbag2_storage/yaml.hpp``, ``rosbag2_storage_mcap/src/mcap_storage.cpp``): the
  ``offered_qos_profiles`` YAML (metadata version 9: policies as strings) and the
  ``rosbag2`` metadata record of an MCAP file.

QoS of a table topic (:func:`qos_of`): every topic is reliable; a latched topic is
``transient_local`` with ``keep_last`` 1 (ROS 2's latching); a ``block`` topic is
``keep_all`` (what rmw_zenoh maps to zenoh's blocking congestion control); a ``drop`` topic
``keep_last`` 10. Deadline, lifespan and lease are infinite (rmw_zenoh implements none).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from mmpc.errors import ConfigError
from mmpc.msgs import codec
from mmpc.msgs.topics import DEFAULT_ROBOT, Topic, check_robot_name

#: Prefix of every rmw_zenoh liveliness token (a hermetic chunk: ``**`` never matches it).
ADMIN_SPACE = "@ros2_lv"
ENTITY_NODE, ENTITY_PUBLISHER, ENTITY_SUBSCRIPTION = "NN", "MP", "MS"
#: ROS 2 distribution of the standard message types (rosbag2's ``ros_distro``).
ROS_DISTRO = "jazzy"
#: rmw's RMW_DURATION_INFINITE as (sec, nsec).
DURATION_INFINITE = (9223372036, 854775807)

# rmw enum values (rmw/types.h), as rmw_zenoh writes them in the QoS chunk.
_HISTORY = {"system_default": 0, "keep_last": 1, "keep_all": 2}
_RELIABILITY = {"system_default": 0, "reliable": 1, "best_effort": 2}
_DURABILITY = {"system_default": 0, "transient_local": 1, "volatile": 2}
_LIVELINESS = {"system_default": 0, "automatic": 1}


@dataclass(frozen=True)
class Qos:
    """A ROS 2 QoS profile (the policies mmpc sets; the durations are infinite)."""

    history: Literal["keep_last", "keep_all"] = "keep_last"
    depth: int = 42  # rmw_zenoh's depth for 0 / keep_all
    reliability: Literal["reliable", "best_effort"] = "reliable"
    durability: Literal["volatile", "transient_local"] = "volatile"
    liveliness: Literal["automatic"] = "automatic"


#: rmw_zenoh's default profile (qos.cpp): fields equal to it are left empty in a token.
RMW_ZENOH_DEFAULT = Qos()


def qos_of(topic: Topic) -> Qos:
    """The QoS of a table topic (module docstring)."""
    if topic.latched:
        return Qos(history="keep_last", depth=1, durability="transient_local")
    if topic.congestion == "block":
        return Qos(history="keep_all", depth=RMW_ZENOH_DEFAULT.depth)
    return Qos(history="keep_last", depth=10)


def qos_keyexpr(qos: Qos) -> str:
    """The QoS chunk of a liveliness token, as rmw_zenoh's ``qos_to_keyexpr`` builds it:
    ``reliability:durability:history,depth:deadline_s,deadline_ns:lifespan_s,lifespan_ns:
    liveliness,lease_s,lease_ns``, a field left empty when it equals rmw_zenoh's default."""
    d = RMW_ZENOH_DEFAULT

    def field(value: int, default: int) -> str:
        return "" if value == default else str(value)

    rel = field(_RELIABILITY[qos.reliability], _RELIABILITY[d.reliability])
    dur = field(_DURABILITY[qos.durability], _DURABILITY[d.durability])
    hist = field(_HISTORY[qos.history], _HISTORY[d.history])
    depth = field(qos.depth, d.depth)
    live = field(_LIVELINESS[qos.liveliness], _LIVELINESS[d.liveliness])
    # deadline, lifespan and lease are rmw_zenoh's defaults (infinite): empty
    return f"{rel}:{dur}:{hist},{depth}:,:,:{live},,"


def qos_yaml(profiles: list[Qos]) -> str:
    """``offered_qos_profiles`` as rosbag2 serialises it (yaml-cpp's ``YAML::Dump`` of a
    sequence of profiles, metadata version 9: policy names as strings)."""
    sec, nsec = DURATION_INFINITE
    out = []
    for q in profiles:
        out.append(
            f"- history: {q.history}\n  depth: {q.depth}\n  reliability: {q.reliability}\n"
            f"  durability: {q.durability}\n  deadline:\n    sec: {sec}\n    nsec: {nsec}\n"
            f"  lifespan:\n    sec: {sec}\n    nsec: {nsec}\n  liveliness: {q.liveliness}\n"
            f"  liveliness_lease_duration:\n    sec: {sec}\n    nsec: {nsec}\n"
            f"  avoid_ros_namespace_conventions: false")
    return "\n".join(out)


def qos_dict(q: Qos) -> dict:
    """One profile as the mapping rosbag2 writes into its metadata (version 9)."""
    sec, nsec = DURATION_INFINITE
    inf = {"sec": sec, "nsec": nsec}
    return {"history": q.history, "depth": q.depth, "reliability": q.reliability, "durability": q.durability,
            "deadline": dict(inf), "lifespan": dict(inf), "liveliness": q.liveliness,
            "liveliness_lease_duration": dict(inf), "avoid_ros_namespace_conventions": False}


# --------------------------------------------------------------------------- type names
def dds_type_name(typename: str) -> str:
    """``pkg/msg/Type`` -> ``pkg::msg::dds_::Type_`` (the CDR type name rmw_zenoh puts in keys)."""
    parts = typename.split("/")
    if len(parts) != 3 or not all(parts):
        raise ConfigError(f"type '{typename}' is not of the form pkg/msg/Type")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type_name(dds_name: str) -> str | None:
    """Inverse of :func:`dds_type_name`; None when ``dds_name`` is not of that form."""
    parts = dds_name.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_") or len(parts[3]) < 2:
        return None
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def type_hash(typename: str) -> str:
    """RIHS01 hash of a type (REP-2011; computed by rosbags from the type definition)."""
    codec.msg_class(typename)
    return _type_hash(typename)


_HASHES: dict[str, str] = {}


def _type_hash(typename: str) -> str:
    h = _HASHES.get(typename)
    if h is None:
        h = _HASHES[typename] = codec.TYPESTORE.hash_rihs01(typename)
    return h


def mangle(name: str) -> str:
    """A name in a liveliness token: every ``/`` replaced by ``%`` (an empty name is ``%``)."""
    return name.replace("/", "%") if name else "%"


def ros_node_name(instance: str) -> str:
    """A valid ROS 2 node name for an mmpc instance name (``-`` becomes ``_``)."""
    name = "".join(c if c.isalnum() or c == "_" else "_" for c in instance)
    return name if name and not name[0].isdigit() else f"n_{name}"


def check_domain_id(domain_id: int) -> int:
    if not isinstance(domain_id, int) or isinstance(domain_id, bool) or not 0 <= domain_id <= 232:
        raise ConfigError(f"ROS domain id {domain_id!r} is invalid (expected an integer 0..232)")
    return domain_id


# --------------------------------------------------------------------------- keys and tokens
def topic_key(domain_id: int, fq_name: str, typename: str) -> str:
    """rmw_zenoh's data key (TopicInfo): ``<domain>/<name without leading and trailing />/<dds type>/<hash>``."""
    return f"{domain_id}/{fq_name.strip('/')}/{dds_type_name(typename)}/{_type_hash(typename)}"


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = "/") -> str:
    """A node's liveliness token (design.md: ``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<ns>/<node>``)."""
    return (f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{node_id}/{ENTITY_NODE}/{mangle(enclave)}/"
            f"{mangle(namespace)}/{node}")


def endpoint_token(domain_id: int, zid: str, node_id: int, entity_id: int, kind: str, namespace: str,
                   node: str, fq_name: str, typename: str, qos: Qos, enclave: str = "/") -> str:
    """A publisher's (``MP``) or subscription's (``MS``) liveliness token (design.md)."""
    if kind not in (ENTITY_PUBLISHER, ENTITY_SUBSCRIPTION):
        raise ValueError(f"entity kind {kind!r} (expected MP or MS)")
    return (f"{ADMIN_SPACE}/{domain_id}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
            f"{mangle(namespace)}/{node}/{mangle(fq_name)}/{dds_type_name(typename)}/"
            f"{_type_hash(typename)}/{qos_keyexpr(qos)}")


@dataclass(frozen=True)
class Ros2Wire:
    """The rmw_zenoh key layout of one robot: the robot is the ROS namespace (``/mm0/cmd``)."""

    robot: str = DEFAULT_ROBOT
    domain_id: int = 0

    def __post_init__(self) -> None:
        check_robot_name(self.robot)
        check_domain_id(self.domain_id)

    @property
    def namespace(self) -> str:
        return f"/{self.robot}"

    def topic_name(self, topic: Topic) -> str:
        """The fully qualified ROS 2 name: ``/<robot>/<name>``."""
        return f"{self.namespace}/{topic.name}"

    def key(self, topic: Topic) -> str:
        """``<domain>/<robot>/<name>/<dds type>/<RIHS01 hash>``."""
        return topic_key(self.domain_id, self.topic_name(topic), topic.type)

    def prefix(self) -> str:
        """Key expression of every topic of the robot: ``<domain>/<robot>/**``."""
        return f"{self.domain_id}/{self.robot}/**"

    def node_token(self, zid: str, node_id: int, node: str) -> str:
        return node_token(self.domain_id, zid, node_id, self.namespace, ros_node_name(node))

    def endpoint_token(self, zid: str, node_id: int, entity_id: int, kind: str, node: str,
                       topic: Topic) -> str:
        return endpoint_token(self.domain_id, zid, node_id, entity_id, kind, self.namespace, ros_node_name(node),
                              self.topic_name(topic), topic.type, qos_of(topic))


@dataclass(frozen=True)
class Ros2Key:
    """A data key of the ROS 2 wire, parsed."""

    domain_id: int
    robot: str  # the first chunk of the name (mmpc's namespace)
    name: str  # the rest: the table's topic name, e.g. "ground_truth/ee_pose"
    type: str  # "pkg/msg/Type"
    type_hash: str


def parse_key(key: str) -> Ros2Key | None:
    """``<domain>/<robot>/<name...>/<dds type>/RIHS01_<hash>`` parsed; None for any other key."""
    parts = str(key).split("/")
    if len(parts) < 5 or not parts[0].isdigit() or not parts[-1].startswith("RIHS01_"):
        return None
    typename = ros_type_name(parts[-2])
    if typename is None or not all(parts[1:-2]):
        return None
    return Ros2Key(int(parts[0]), parts[1], "/".join(parts[2:-2]), typename, parts[-1])
