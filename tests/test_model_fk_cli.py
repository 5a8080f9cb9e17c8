"""`mmpc fk` as a user runs it: a subprocess, its output, its exit codes."""
import json
import subprocess
import sys

import numpy as np
import pytest

from mmpc.model.robot import cached_robot

Q_START = ["0", "-0.1736032339110978", "0", "0.457539076097063", "0", "-0.2839358421859652", "0"]


def mmpc(*args):
    return subprocess.run([sys.executable, "-m", "mmpc.cli", *args], capture_output=True, text=True, timeout=60)


def test_json_output_matches_the_model():
    proc = mmpc("fk", "--q", *Q_START, "--base", "1.5", "-0.5", "0.3", "--json")
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    robot = cached_robot("paper")
    q = np.array(Q_START, dtype=float)
    p, R = robot.fk_world_ee((1.5, -0.5, 0.3), q)
    assert np.allclose(rep["p_world_ee_m"], p, atol=1e-12) and np.allclose(rep["R_world_ee"], R, atol=1e-12)
    assert np.allclose(rep["zyx_rad"], [0.3, 0, 0], atol=1e-12)
    assert abs(rep["manipulability"] - robot.manipulability(q)) < 1e-15 and rep["outside_limits"] == []


def test_text_output_and_pedestal_variant():
    proc = mmpc("fk", "--q", "0", "0", "0", "0", "0", "0", "0", "--variant", "pedestal")
    assert proc.returncode == 0, proc.stderr
    assert "1.655900" in proc.stdout and "det(J J^T)" in proc.stdout   # 0.745 + 0.9109 m straight up
    proc = mmpc("fk", "--q", "0", "0", "0", "5", "0", "0", "0")
    assert proc.returncode == 0 and "outside limits   wam_j4" in proc.stdout


@pytest.mark.parametrize("args", [
    ["--q", "1", "2", "3"],                                  # wrong count
    ["--q", "0", "0", "0", "0", "0", "0", "0", "0"],         # too many
    ["--q", "0", "0", "0", "0", "0", "0", "x"],              # not a number
    ["--q", "0", "0", "0", "0", "0", "0", "nan"],            # NaN
    ["--q", "0", "0", "0", "0", "0", "0", "inf"],
    ["--q", *Q_START, "--base", "1", "2"],                   # base needs 3
    ["--q", *Q_START, "--variant", "tall"],
    [],                                                      # --q missing
])
def test_bad_input_is_one_line_and_exit_2(args):
    proc = mmpc("fk", *args)
    assert proc.returncode == 2
    assert proc.stdout == "" and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith("mmpc fk: error:")
