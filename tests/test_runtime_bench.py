"""`mmpc bench` dispatches to its suites (figures are printed, never asserted)."""
import json
import subprocess

from mmpc.msgs import topics
from mmpc.runtime.processes import mmpc_command


def test_bench_transport_codec_only_reports_every_table_type():
    r = subprocess.run(mmpc_command("bench", "--transport", "--codec-only", "--codec-time-s", "0.001", "--json"),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    codec = json.loads(r.stdout)["codec"]
    assert set(codec) == {t.type for t in topics.TOPICS.values()}
    assert all(v["bytes"] > 0 and v["encode_us"] > 0 and v["decode_us"] > 0 for v in codec.values())


def test_suite_options_stay_with_their_suite():
    r = subprocess.run(mmpc_command("bench", "--transport", "--help"), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "mmpc bench --transport" in r.stdout and "--messages" in r.stdout
    r = subprocess.run(mmpc_command("bench", "--transport", "--no-such-option"), capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--no-such-option" in r.stderr


def test_the_planner_core_bench_times_the_command_path_of_a_real_loop():
    """mmpc bench --planner --core: it runs and its figures are ordered (no speed asserted)."""
    from mmpc.tools import bench_planner_core

    out = bench_planner_core.measure(periods=20, scenario=1)
    assert out["periods"] == 10 and 0.0 < out["median_us"] <= out["p90_us"] <= out["p99_us"]
