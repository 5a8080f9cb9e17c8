"""The viewer node's parameters (the schema the launcher validates; no heavy imports here)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ViewerParams:
    host: str = "127.0.0.1"  # address the WebSocket server binds to (localhost only unless changed)
    port: int = 8765  # Foxglove's default port; 0 = any free port (printed at start)
    depth: int = 10_000  # samples the receive queue holds (a ring: a slow viewer never slows the robot)
    batch: int = 2000  # samples forwarded per loop pass at most
