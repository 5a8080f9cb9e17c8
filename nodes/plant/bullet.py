"""pybullet's functions bound to one physics client (the plant's and the contact checker's)."""
from __future__ import annotations

import functools

__all__ = ["BoundBullet"]


class BoundBullet:
    """pybullet's functions bound to one physics client (bound once, then cached: a step
    makes several calls, and pybullet_utils' BulletClient re-binds on every access)."""

    def __init__(self, client_id: int) -> None:
        self.client_id, self.connected = client_id, True

    def __getattr__(self, name: str):
        import pybullet

        value = getattr(pybullet, name)
        if callable(value):
            value = functools.partial(value, physicsClientId=self.client_id)
        setattr(self, name, value)
        return value
