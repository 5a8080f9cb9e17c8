"""``mmpc obstacles FILE.yaml``: replace the obstacle set of a running graph (the ``obstacles`` topic).

    mmpc obstacles my_obstacles.yaml                 # a YAML file with an `obstacles:` list (a launch file works)
    mmpc obstacles --clear                           # no obstacles
    mmpc obstacles new.yaml --check                  # validate only
    mmpc obstacles new.yaml --hold-s 60              # keep answering late subscribers for a minute

The file is validated first (:func:`mmpc.model.obstacles.parse_obstacles`; exit 2 with a
one-line error). Then the set goes out once on ``mmpc/<robot>/obstacles`` as a MarkerArray
(:mod:`mmpc.msgs.obstacles`), and the command waits for the answers of the nodes that use it
(``obstacles <instance>: ...`` or ``obstacles_rejected <instance>: <reason>`` on ``events``) and
prints them. Exit 0 when every node in ``--expect`` accepted the set, 1 when one refused it or
did not answer within ``--timeout-s``.
"""
from __future__ import annotations

import argparse
import sys
import time

from mmpc import config
from mmpc.errors import ConfigError
from mmpc.model.obstacles import Obstacle, parse_obstacles
from mmpc.msgs import topics

__all__ = ["load_obstacle_file", "add_arguments", "run"]


def load_obstacle_file(path: str) -> tuple[Obstacle, ...]:
    """The obstacles of a YAML file: its top-level ``obstacles:`` list (a launch file's section)."""
    doc = config.load_yaml(path)
    if "obstacles" not in doc:
        raise ConfigError(f"{path}: missing key 'obstacles' (expected a list of obstacles: name, kind, "
                          "center_world_m, size_m, yaw_rad)")
    return parse_obstacles(doc["obstacles"] or [], source=f"{path}: obstacles")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", nargs="?", help="YAML file with a top-level `obstacles:` list")
    parser.add_argument("--clear", action="store_true", help="send the empty set (no obstacles)")
    parser.add_argument("--check", action="store_true", help="validate the file, print the set, send nothing")
    parser.add_argument("--robot", default=topics.DEFAULT_ROBOT, help=f"robot name (default {topics.DEFAULT_ROBOT})")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE.json5", help="zenoh config file used as the base")
    parser.add_argument("--expect", default="planner,plant", metavar="NAMES",
                        help="instances whose answer to wait for (default planner,plant; '' waits for none)")
    parser.add_argument("--timeout-s", type=float, default=10.0, help="how long to wait for the answers (default 10 s)")
    parser.add_argument("--hold-s", type=float, default=0.0,
                        help="then keep answering late subscribers (latched) this long (default 0)")


def run(args: argparse.Namespace) -> int:
    if args.clear == bool(args.file):
        raise ConfigError("mmpc obstacles: give a FILE.yaml or --clear (one of the two)")
    obstacles = () if args.clear else load_obstacle_file(args.file)
    from mmpc.msgs import obstacles as obstacle_msgs

    print(f"obstacles: {obstacle_msgs.describe(obstacles)}")
    if args.check:
        return 0
    from mmpc.runtime.session import ZenohParams, open_session, session_params_from_args
    from mmpc.runtime.wire import Inbox, Outbox

    expect = [n for n in args.expect.split(",") if n]
    try:
        session = open_session(session_params_from_args(ZenohParams(), connect=args.connect,
                                                        config_file=args.zenoh_config))
    except ConnectionError as exc:
        print(f"mmpc obstacles: error: {exc}", file=sys.stderr)
        return 1
    try:
        events = Inbox(session, "events", args.robot, depth=256)
        out = Outbox(session, "obstacles", args.robot)
        time.sleep(0.3)  # let the subscriptions meet the router before the put
        out.put(obstacle_msgs.markers_msg(obstacles, time.time_ns()))
        answers: dict[str, tuple[str, str]] = {}
        deadline = time.monotonic() + args.timeout_s
        while time.monotonic() < deadline and not set(expect) <= set(answers):
            out.serve_queries()
            rx = events.try_recv()
            if rx is None:
                time.sleep(0.01)
                continue
            word, _, detail = rx.msg.data.partition(" ")
            if word in ("obstacles", "obstacles_rejected"):
                name, _, text = detail.partition(": ")
                answers[name] = (word, text)
                print(f"{name}: {'accepted' if word == 'obstacles' else 'REFUSED'}: {text}")
        hold_until = time.monotonic() + args.hold_s
        while time.monotonic() < hold_until:
            out.serve_queries()
            time.sleep(0.02)
    finally:
        session.close()
    missing = [n for n in expect if n not in answers]
    if missing:
        print(f"no answer from {', '.join(missing)} within {args.timeout_s:g} s", file=sys.stderr)
    refused = [n for n, (w, _) in answers.items() if w == "obstacles_rejected"]
    return 1 if (missing or refused) else 0


if __name__ == "__main__":
    from mmpc.cli import main

    sys.exit(main(["obstacles", *sys.argv[1:]]))
