"""Two robots on one network, in lockstep (slow): launch_configs/two_robots.yaml, mm0 on Table 1's
scenario 3 and mm1 on scenario 5, each its own plant, estimator and planner, one logger.

Both converge, each judged on its own ground truth (read here with rosbags from /mm0/... and
/mm1/...) against its own scenario's reference; no command crosses: the publishers (gids) of
/mm0/cmd and /mm1/cmd are disjoint and each on its own robot's key, and mm1's plant accepted no
more commands than mm1's planner sent (none rejected); `mmpc report` gives one row a robot.
"""
from __future__ import annotations

import json
import subprocess

import pytest
from mcap.reader import make_reader

from helpers_e2e import final_errors, launch_argv, log_tail, read_log
from mmpc.model.scenarios import load_scenarios

pytestmark = pytest.mark.slow

ROBOTS = {"mm0": 3, "mm1": 5}


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    out = tmp_path_factory.mktemp("two")
    mcap, log = out / "two.mcap", out / "two.log"
    _, argv = launch_argv("two_robots.yaml", {"nodes.logger.params.out": json.dumps(str(mcap))})
    with open(log, "w") as f:
        code = subprocess.run(argv, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, timeout=900).returncode
    return mcap, log, code


def _table1_pose(scenario_id):
    s = load_scenarios()[scenario_id]
    from mmpc.model.pose import zyx_from_rot

    return [*s.p_ref, *zyx_from_rot(s.R_ref)]


def test_both_robots_converge_each_judged_on_its_own_ground_truth(two):
    mcap, log, code = two
    assert code == 0, log_tail(log)
    assert "every robot" in log.read_text()  # the run ended once both planners had said their word
    msgs = read_log(mcap)
    for robot, sid in ROBOTS.items():
        sub = {t[len(robot) + 1:]: v for t, v in msgs.items() if t.startswith(f"/{robot}/")}
        assert sub.get("/ground_truth/ee_pose"), (robot, sorted(msgs)[:20])
        e_p, e_th = final_errors(sub, _table1_pose(sid))
        assert e_p < 1e-3 and e_th < 1e-5, (robot, e_p, e_th)
        events = [m.data for _, m in sub["/events"]]
        assert any(e.startswith("converged ") for e in events), (robot, events)


def test_no_command_crosses_between_the_robots(two):
    mcap, log, _ = two
    streams: dict[str, set] = {}
    keys: dict[str, set] = {}
    with open(mcap, "rb") as f:
        for m in make_reader(f).iter_metadata():
            if m.name == "mmpc.stream" and m.metadata["topic"].endswith("/cmd"):
                streams.setdefault(m.metadata["topic"], set()).add(m.metadata["gid"])
                keys.setdefault(m.metadata["topic"], set()).add(m.metadata["zenoh_key"])
    assert keys == {"/mm0/cmd": {"mmpc/mm0/cmd"}, "/mm1/cmd": {"mmpc/mm1/cmd"}}, keys
    assert not streams["/mm0/cmd"] & streams["/mm1/cmd"]
    msgs = read_log(mcap)
    sent = len(msgs["/mm1/cmd"])
    drives = [{kv.key: kv.value for kv in st.values} for _, m in msgs["/mm1/diagnostics"] for st in m.status
              if st.name == "plant1: drives" and any(kv.key == "commands.accepted" for kv in st.values)]
    assert drives, log_tail(log)
    last = drives[-1]
    assert 0 < int(last["commands.accepted"]) <= sent and int(last["commands.rejected"]) == 0, (last, sent)


def test_the_report_has_one_row_a_robot(two, tmp_path):
    from mmpc.tools.report import write_report

    mcap, _, _ = two
    write_report([mcap], tmp_path)
    runs = {r["name"]: r for r in json.loads((tmp_path / "summary.json").read_text())["runs"]}
    assert set(runs) == {"two mm0", "two mm1"}
    msgs = read_log(mcap)
    for robot, sid in ROBOTS.items():
        r = runs[f"two {robot}"]
        sub = {t[len(robot) + 1:]: v for t, v in msgs.items() if t.startswith(f"/{robot}/")}
        e_p, _ = final_errors(sub, _table1_pose(sid))
        assert r["converged"] and r["reference_source"] == "goal/active"
        assert r["final_position_error_m"] == pytest.approx(e_p, abs=1e-9)
