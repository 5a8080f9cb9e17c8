"""The layout: the top-level ``mmpc/`` link tree mirrors the mapping of setup.py (tools and editors
follow it without an install), and a non-editable install carries its data (slow)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

import mmpc.paths

ROOT = Path(__file__).resolve().parents[1]


def test_the_link_tree_is_the_package_mapping():
    links = {p.name: p for p in (ROOT / "mmpc").iterdir() if p.name != "__pycache__"}
    expected = {p.name: p for p in (ROOT / "nodes").iterdir() if p.name != "__pycache__"}
    expected.update(msgs=ROOT / "msgs", tools=ROOT / "tools")
    missing = sorted(set(expected) - set(links))
    assert not missing, f"mmpc/ lacks links for {missing}: `ln -s ../nodes/<name> mmpc/<name>`"
    assert sorted(set(links) - set(expected)) == []
    for name, link in links.items():
        assert link.is_symlink() and not Path(os.readlink(link)).is_absolute(), f"mmpc/{name}: a relative link"
        assert link.resolve() == expected[name].resolve(), name


def test_a_checkout_reads_its_data_in_place():
    assert not mmpc.paths.INSTALLED
    assert mmpc.paths.URDF_DIR == ROOT / "urdf" and mmpc.paths.LAUNCH_DIR == ROOT / "launch_configs"
    assert (mmpc.paths.MSG_DIR / "Command.msg").is_file()


@pytest.mark.slow
def test_a_non_editable_install_finds_its_data_from_anywhere(tmp_path):
    target = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    env = dict(os.environ, PYTHONPATH=str(target))
    code = ("import mmpc.paths as p, mmpc.model.scenarios as s; "
            "print(p.INSTALLED, p.URDF_DIR.parent == p.REPO_ROOT, sorted(s.load_scenarios()), "
            "(p.LAUNCH_DIR / 'common.yaml').is_file(), (p.MSG_DIR / 'Command.msg').is_file())")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split("\n")[0] == "True True [1, 2, 3, 4, 5, 6, 7, 8] True True", r.stdout
    where = subprocess.run([sys.executable, "-c", "import mmpc; print(mmpc.__file__)"], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=60).stdout
    assert where.startswith(str(target)), where
    r = subprocess.run([sys.executable, "-m", "mmpc.cli", "launch", str(target / "mmpc" / "launch_configs" / "default.yaml"),
                        "--check"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "OK (4 nodes" in r.stdout, r.stdout + r.stderr
