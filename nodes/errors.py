"""The project's exceptions: one root, subclasses that also inherit the matching builtin.

A message says what went wrong, where (file, key, topic), and what to do instead, on one line.
"""


class MmpcError(Exception):
    """Root of every error this project raises on purpose."""


class ConfigError(MmpcError, ValueError):
    """A config or launch file is invalid: names the file, the key and what was expected."""


class ModelError(MmpcError, ValueError):
    """The robot model (URDF) is missing something the code needs, or an input is out of range."""


class MessageError(MmpcError, ValueError):
    """A sample could not be decoded or failed validation (topic, reason)."""


class SolverError(MmpcError, RuntimeError):
    """A solver could not be built or used (never raised from inside a control loop)."""
