"""``mmpc router``: a zenoh session in router mode that serves until SIGINT or SIGTERM.

No ``zenohd`` is installable from the package registries; this is the same router, from
zenoh-python. A stock ``zenohd`` works in its place: ``mmpc router --print-config`` prints
the JSON5 config to give it (``zenohd -c router.json5``).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading

from mmpc.runtime.session import DEFAULT_ROUTER_ENDPOINT, ZenohParams, open_session, zenoh_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help=f"endpoint to listen on (repeatable; default {DEFAULT_ROUTER_ENDPOINT})")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", help="another router to connect to (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE.json5", help="zenoh config file used as the base")
    parser.add_argument("--print-config", action="store_true", help="print the effective zenoh config (JSON5) and exit")


def params_from_args(args: argparse.Namespace) -> ZenohParams:
    return ZenohParams(mode="router", listen=args.listen, connect=args.connect,
                       config_file=args.zenoh_config, open_timeout_s=0.0)


def _without_nulls(value):
    if isinstance(value, dict):
        return {k: _without_nulls(v) for k, v in value.items() if v is not None and _without_nulls(v) != {}}
    return value


def run(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    if args.print_config:
        conf = zenoh_config(params, default_mode="router")
        keys = ["mode", "connect", "listen", "scouting"]
        print(json.dumps({k: _without_nulls(json.loads(conf.get_json(k))) for k in keys}, indent=2))
        return 0
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(params, default_mode="router")
    try:
        listen = ", ".join(params.listen or [DEFAULT_ROUTER_ENDPOINT])
        print(f"mmpc router: serving on {listen} (zid {session.zid()})", flush=True)
        parent = os.environ.get("MMPC_PARENT_PID", "")
        while not stop.wait(0.5):
            if parent.isdigit() and os.getppid() != int(parent):  # started by mmpc launch / tests: not outlive it
                print("mmpc router: the process that started it is gone: stopping", flush=True)
                break
    finally:
        session.close()
    print("mmpc router: stopped", flush=True)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="mmpc router")
    add_arguments(parser)
    sys.exit(run(parser.parse_args()))
