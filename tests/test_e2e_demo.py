"""The README's first command, ``make demo``, run exactly as written on a fresh clone (slow).

The clone is ``git clone`` of this repository when its working tree is clean, else a copy of
the files a commit of the tree would hold (tracked and untracked, minus what .gitignore
ignores): either way nothing of this checkout's .venv, runs/ or caches comes along. ``make``
then creates the clone's own .venv, installs the project into it and runs scenario 4 through
the whole stack. The README's second command, ``make test``, is what .ci/run runs.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mmpc.paths import REPO_ROOT

pytestmark = pytest.mark.slow


def _fresh_clone(dst: Path) -> Path:
    if shutil.which("git") is None or not (REPO_ROOT / ".git").exists():
        pytest.skip("needs git and a git checkout")
    git = lambda *a: subprocess.run(["git", *a], cwd=REPO_ROOT, capture_output=True, check=True).stdout  # noqa: E731
    if not git("status", "--porcelain").strip():
        subprocess.run(["git", "clone", "--quiet", str(REPO_ROOT), str(dst)], check=True)
        return dst
    for rel in git("ls-files", "-z", "--cached", "--others", "--exclude-standard").decode().split("\0"):
        src = REPO_ROOT / rel
        if rel and src.is_file():  # a tracked file deleted in the tree is not there
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    return dst


def _shell_env() -> dict[str, str]:
    """This environment as a new shell would have it: no activated venv."""
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME")}
    venv_bin = str(Path(sys.prefix) / "bin")
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if p != venv_bin)
    return env


def test_make_demo_on_a_fresh_clone(tmp_path):
    clone = _fresh_clone(tmp_path / "clone")
    assert not (clone / ".venv").exists() and not (clone / "runs").exists()
    r = subprocess.run(["make", "demo"], cwd=clone, env=_shell_env(), capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, f"make demo exited {r.returncode}\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}"
    out = clone / "runs" / "demo"
    for name in ("scenario_4.mcap", "scenario_4.log", "ee_path.png", "position_error.png", "orientation_error.png",
                 "solve_time.png", "scenarios.md", "summary.md"):
        assert (out / name).stat().st_size > 0, name
    row = next(line for line in r.stdout.splitlines() if line.startswith("| scenario_4 "))
    assert [c.strip() for c in row.strip("|").split("|")][2] == "yes", row
    assert "| paper (Sec. 4)" in r.stdout
    # the clone ran its own code, from its own venv
    where = subprocess.run([str(clone / ".venv" / "bin" / "python"), "-c", "import mmpc.paths; print(mmpc.paths.REPO_ROOT)"],
                           capture_output=True, text=True, env=_shell_env(), cwd=tmp_path, check=True).stdout.strip()
    assert Path(where) == clone.resolve()
