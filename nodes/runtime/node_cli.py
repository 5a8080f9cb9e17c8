"""``mmpc node KIND``: run one node as this process (what the launcher and the test fixture start).

    mmpc node talker --params talker.yaml --set rate_hz=50 --robot mm0 --timing realtime

Parameters apply in order: the schema's defaults, each ``--params`` file, ``--params-json``
(the launcher's resolved parameters), then each ``--set key.sub=value``. ``--print-params``
prints the result as YAML and exits. Exit codes: 0 after SIGINT/SIGTERM or a normal end,
1 on a failure at run time, 2 on bad parameters (one-line error).
"""
from __future__ import annotations

import argparse
import json
import sys

import yaml

from mmpc import config
from mmpc.errors import ConfigError
from mmpc.runtime import registry
from mmpc.runtime.node import NodeContext
from mmpc.runtime.session import ZenohParams, session_params_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("kind", help=f"node type: {', '.join(registry.NODES)}")
    parser.add_argument("--name", help="instance name (default: the node type)")
    parser.add_argument("--params", action="append", default=[], metavar="FILE.yaml", help="parameter file (repeatable)")
    parser.add_argument("--params-json", metavar="JSON", help="parameters as a JSON mapping (used by mmpc launch)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="one parameter (repeatable, YAML value)")
    parser.add_argument("--robot", default="mm0", help="robot name: keys mmpc/<robot>/... (default mm0)")
    parser.add_argument("--timing", choices=["realtime", "lockstep"], default="realtime")
    parser.add_argument("--wire", choices=["mmpc", "ros2"], default="mmpc",
                        help="key layout: mmpc (mmpc/<robot>/<name>) or ros2 (rmw_zenoh's; default mmpc)")
    parser.add_argument("--ros-domain-id", type=int, default=0, help="ROS_DOMAIN_ID of the ros2 wire (default 0)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario-json", metavar="JSON", help="the resolved scenario (used by mmpc launch)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to (repeatable)")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", help="zenoh endpoint to listen on (repeatable)")
    parser.add_argument("--zenoh-config", metavar="FILE.json5", help="zenoh config file used as the base")
    parser.add_argument("--poll-s", type=float, default=None, help="longest idle sleep of the loop, s (default 0.005)")
    parser.add_argument("--diagnostics-period-s", type=float, default=None,
                        help="period of the regular diagnostics report, s (default 1)")
    parser.add_argument("--print-params", action="store_true", help="print the resolved parameters and exit")


def _json(text: str, what: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{what}: invalid JSON: {exc.msg} at column {exc.colno}") from None
    if not isinstance(value, dict):
        raise ConfigError(f"{what}: expected a JSON mapping, got {type(value).__name__}")
    return value


def resolve_params(kind: str, files: list[str], params_json: str | None, sets: list[str]):
    """The node's parameter dataclass instance from the layers (raises ConfigError)."""
    cls = registry.params_class(kind)
    layers = [(f, config.load_yaml(f)) for f in files]
    if params_json is not None:
        layers.append(("--params-json", _json(params_json, "--params-json")))
    if sets:
        layers.append(("--set", config.parse_set(sets)))
    return config.load(cls, layers)


def run(args: argparse.Namespace) -> int:
    spec = registry.spec(args.kind)
    params = resolve_params(spec.kind, args.params, args.params_json, args.set)
    if args.print_params:
        print(yaml.safe_dump(config.to_dict(params), sort_keys=False), end="")
        return 0
    zenoh_params = session_params_from_args(ZenohParams(), connect=args.connect, listen=args.listen,
                                            config_file=args.zenoh_config)
    scenario = None if args.scenario_json is None else _json(args.scenario_json, "--scenario-json")
    ctx = NodeContext(instance=args.name or spec.kind, kind=spec.kind, robot=args.robot, timing=args.timing,
                      seed=args.seed, wire=args.wire, domain_id=args.ros_domain_id, scenario=scenario,
                      zenoh=zenoh_params)
    if args.poll_s is not None:
        ctx.poll_s = args.poll_s
    if args.diagnostics_period_s is not None:
        ctx.diagnostics_period_s = args.diagnostics_period_s
    node = registry.node_class(spec.kind)(params, ctx)
    try:
        return node.run()
    except ConnectionError as exc:
        print(f"mmpc node {ctx.instance}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    from mmpc.cli import main

    sys.exit(main(["node", *sys.argv[1:]]))
