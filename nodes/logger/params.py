"""The logger node's parameters (the schema the launcher validates; no heavy imports here)."""
from __future__ import annotations

from dataclasses import dataclass

# The chunk and flush policy (see mmpc.logger.recorder): what a SIGKILL can cost at most.
CHUNK_SIZE_BYTES = 512 * 1024  # uncompressed; ~3000 Command-sized samples
CHUNK_MAX_AGE_S = 0.5  # an open chunk older than this is closed at the next tick
LOSS_METADATA_PERIOD_S = 5.0  # loss counts written to the file this often while recording


@dataclass
class LoggerParams:
    out: str = "runs"  # a folder (one file run_<YYYYmmdd-HHMMSS>.mcap a run) or a path ending in .mcap
    launch_config: str = ""  # launch file recorded in the file's metadata (path; "" = none)
    urdf: str = ""  # URDF recorded in the metadata ("" = the text of the first robot_description sample)
    depth: int = 200_000  # samples the receive FIFO holds; a full FIFO back-pressures the publishers
    chunk_size_bytes: int = CHUNK_SIZE_BYTES  # a chunk closes at this uncompressed size ...
    chunk_max_age_s: float = CHUNK_MAX_AGE_S  # ... or when it is this old (bounds the loss on SIGKILL)
    fsync: bool = True  # fdatasync each closed chunk (survives power loss, not only a kill)
    loss_period_s: float = LOSS_METADATA_PERIOD_S  # how often the loss counts go into the file, s
    batch: int = 2000  # samples written per loop pass at most (then timers and diagnostics run)
    robots: list[str] | None = None  # several robots in one file: their names (topics /<robot>/<name>); None: its own
