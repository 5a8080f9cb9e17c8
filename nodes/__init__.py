"""mmpc: end-effector NMPC of a 10-DOF mobile manipulator, as zenoh nodes."""
__version__ = "0.1.0"
