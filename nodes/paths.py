"""Where the project's data lives: the one place that knows the layout.

In a checkout (editable install, or the ``mmpc/`` link tree at the top level) ``urdf/``,
``launch_configs/`` and ``msgs/msg/`` sit beside ``nodes/``; a non-editable install ships them
inside the package (``setup.py``): ``site-packages/mmpc/urdf`` and so on.
"""
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent  # nodes/ in a checkout (links resolved), mmpc/ when installed
#: True for a non-editable install (the data inside the package).
INSTALLED = (_PACKAGE_DIR / "urdf").is_dir()
#: The folder holding urdf/, launch_configs/ and msgs/: the checkout's root, or the installed package.
REPO_ROOT = _PACKAGE_DIR if INSTALLED else _PACKAGE_DIR.parent
URDF_DIR = REPO_ROOT / "urdf"
LAUNCH_DIR = REPO_ROOT / "launch_configs"
MSG_DIR = REPO_ROOT / "msgs" / "msg"
