"""mmpc.msgs: the wire contract (ROS 2 message types over zenoh)."""
