"""Which keys and encodings the nodes use: the ``mmpc`` layout (the default) or ``ros2``.

Both are built from the one topic table (``mmpc.msgs.topics``):

========  ==============================================  =================================
wire      data key of topic ``cmd``, robot ``mm0``         encoding
========  ==============================================  =================================
mmpc      ``mmpc/mm0/cmd``                                 ``application/cdr;mmpc_msgs/msg/Command``
ros2      ``<domain>/mm0/cmd/mmpc_msgs::msg::dds_::        none (as rmw_zenoh: the key names
          Command_/RIHS01_<sha256>``                       the type)
========  ==============================================  =================================

Payloads (CDR) and attachments (rmw_zenoh's 33 bytes) are the same on both. On ``ros2`` the
robot is the ROS 2 namespace (``/mm0/cmd``), every node, publisher and subscription also
holds rmw_zenoh's liveliness token (``mmpc.msgs.ros2.Ros2Wire``), and latched topics go
through zenoh's AdvancedPublisher (a cache of 1) and AdvancedSubscriber (history on late
join), as rmw_zenoh does for transient-local durability.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from mmpc.errors import ConfigError
from mmpc.msgs import codec, ros2
from mmpc.msgs.topics import DEFAULT_ROBOT, Topic, check_robot_name, robot_prefix

Wire = Literal["mmpc", "ros2"]
WIRES: tuple[str, ...] = ("mmpc", "ros2")


def check_wire(wire: str) -> str:
    if wire not in WIRES:
        raise ConfigError(f"wire '{wire}' is unknown (expected one of: {', '.join(WIRES)})")
    return wire


@dataclass(frozen=True)
class Layout:
    """The key layout of one robot on one wire."""

    wire: Wire = "mmpc"
    robot: str = DEFAULT_ROBOT
    domain_id: int = 0  # ROS_DOMAIN_ID (ros2 wire only)

    def __post_init__(self) -> None:
        check_wire(self.wire)
        check_robot_name(self.robot)
        ros2.check_domain_id(self.domain_id)

    @property
    def is_ros2(self) -> bool:
        return self.wire == "ros2"

    @property
    def ros2(self) -> ros2.Ros2Wire:
        return ros2.Ros2Wire(self.robot, self.domain_id)

    def key(self, topic: Topic) -> str:
        return self.ros2.key(topic) if self.is_ros2 else topic.key(self.robot)

    def encoding(self, topic: Topic) -> str | None:
        """The encoding a publisher sets (None: none, zenoh's default ``zenoh/bytes``)."""
        return None if self.is_ros2 else codec.encoding_for(topic.type)

    def prefix(self) -> str:
        """Key expression of every topic of the robot."""
        return self.ros2.prefix() if self.is_ros2 else robot_prefix(self.robot)
