"""``mmpc goal``'s pure parts: the pose on the command line and the reading of the planner's events."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mmpc.cli import main as mmpc_main
from mmpc.errors import ConfigError
from mmpc.model.pose import rot_from_quat, rot_zyx
from mmpc.tools.goal import GoalWatcher, parse_goal


def test_table1_angles_and_quaternions():
    g = parse_goal(["0.1", "0.2", "0.9", "0", "pi/2", "-pi"])
    assert np.allclose(g.p_world_m, [0.1, 0.2, 0.9]) and np.allclose(g.R_world_ee, rot_zyx(0, math.pi / 2, -math.pi))
    q = parse_goal(["1", "2", "0.9"], ["0", "0", "2", "0"])  # normalised
    assert np.allclose(q.R_world_ee, rot_from_quat([0, 0, 1, 0]))


@pytest.mark.parametrize("values,quat,what", [
    (["1", "2"], None, "expected X Y Z A B C"), (["1", "2", "3", "0", "0", "x"], None, "goal C"),
    (["1", "2", "3", "0", "0", "nan"], None, "finite"), (["1", "2", "3"], ["0", "0", "0", "0"], "non-zero"),
    (["1", "2", "3", "0", "0", "0"], ["0", "0", "0", "1"], "X Y Z with --quat")])
def test_bad_input_is_one_config_error(values, quat, what):
    with pytest.raises(ConfigError, match=what):
        parse_goal(values, quat)


def test_bad_input_exits_2_with_one_line(capsys):
    assert mmpc_main(["goal", "1", "2", "oops", "0", "0", "0"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "goal Z" in err


def test_the_watcher_follows_its_own_goal_only():
    w = GoalWatcher()
    assert w.on_event("converged t=3s goal=0") is None  # not ours: nothing accepted yet
    assert "goal 4" in w.on_event("goal p=[1, 2, 3] m (reference topic) goal=4")
    assert w.on_event("converged t=9s goal=3") is None and w.done is None
    w.on_event("stuck t=10s goal=4 reason=x")
    w.on_event("converged t=12s position_error_m=0.0004 goal=4")
    assert w.done.code == 0
    r = GoalWatcher()
    r.on_event("goal_rejected reference rejected: z=1.6 m not in [0.4, 1.43]")
    assert r.done.code == 1 and "z=1.6 m" in r.done.message
    g = GoalWatcher()
    g.on_event("goal p=.. goal=1")
    g.on_event("gave_up t=40s goal=1 reason=no progress")
    assert g.done.code == 1 and "no progress" in g.done.message
    s = GoalWatcher()
    s.on_event("goal p=.. goal=1")
    s.on_event("goal p=.. goal=2")
    assert s.done.code == 1 and "replaced" in s.done.message
