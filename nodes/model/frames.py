"""The frame names every part uses (one definition; CONTRIBUTING.md "Names, frames and units").

``world`` is the inertial frame; ``odom`` coincides with it (the estimator publishes a static
identity ``world -> odom``), and every pose on the wire is stamped in ``odom``. ``base_link``
and ``ee_link`` are the URDF's links of the base's centre of rotation and of the tool.
"""
from __future__ import annotations

__all__ = ["WORLD_FRAME", "ODOM_FRAME", "BASE_FRAME", "EE_FRAME", "INERTIAL_FRAMES"]

WORLD_FRAME = "world"   # inertial; the parent of odom (identity)
ODOM_FRAME = "odom"     # the frame of every pose on the wire (= world)
BASE_FRAME = "base_link"
EE_FRAME = "ee_link"
#: header.frame_id values taken as the inertial frame on input (no tf lookup; "" = unset).
INERTIAL_FRAMES: tuple[str, ...] = (ODOM_FRAME, WORLD_FRAME, "")
