"""Where the project's data lives: the one place that knows the repository layout."""
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
URDF_DIR = REPO_ROOT / "urdf"
LAUNCH_DIR = REPO_ROOT / "launch_configs"
MSG_DIR = REPO_ROOT / "msgs" / "msg"
