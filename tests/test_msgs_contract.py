"""msgs/README.md's client, written without this repository's code, talks to a live node."""
import os
import re
import subprocess
import sys

from mmpc.msgs import codec, readme


def _client_code() -> str:
    text = readme.README.read_text()
    section = text[text.index("## A client in a few lines"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readme_client_round_trips_through_an_echo_node(start_node, zenoh_router, robot_name, tmp_path):
    start_node("echo")
    script = tmp_path / "client.py"
    script.write_text(_client_code())
    env = {**os.environ, "MMPC_ZENOH_CONNECT": zenoh_router.endpoint, "MMPC_ROBOT": robot_name,
           "MMPC_MSG_DIR": str(codec.MSG_DIR)}
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "mmpc_msgs/msg/Command seq=1 joint_velocities[0]=42.0"
    assert "import mmpc" not in _client_code() and "from mmpc" not in _client_code()
