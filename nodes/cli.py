"""The ``mmpc`` command: one entry point, one subcommand a module.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; it is imported only when used, so ``mmpc --help`` stays fast.
Exit codes: 0 success, 1 failure at run time, 2 bad input (one-line error on stderr).
"""
from __future__ import annotations

import argparse
import importlib
import sys

from mmpc.errors import MmpcError

# name -> (module, one-line help). Add a line here to add a subcommand.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "fk": ("mmpc.model.fk_cli", "forward kinematics: end-effector pose and manipulability"),
    "node": ("mmpc.runtime.node_cli", "run one node (plant, estimator, planner, logger, ...) as this process"),
    "router": ("mmpc.runtime.router", "a zenoh router (router-mode session) serving until Ctrl-C"),
    "launch": ("mmpc.runtime.launch", "start the router and the nodes of a launch file"),
    "goal": ("mmpc.tools.goal", "send a goal pose to a running robot; follow it to convergence (exit 0) or refusal (1)"),
    "obstacles": ("mmpc.tools.obstacles", "replace the obstacle set of a running graph from a YAML file"),
    "bench": ("mmpc.tools.bench", "benchmarks: the OCP (default), --transport, ..."),
    "recover": ("mmpc.logger.recover", "rewrite a cut MCAP log (after a crash) into a valid file"),
    "certs": ("mmpc.runtime.certs_cli", "a dev CA, TLS certificates per identity and secured zenoh configs (two hosts)"),
    "replay": ("mmpc.tools.replay", "play an MCAP log back on zenoh (original keys, encodings, attachments)"),
    "report": ("mmpc.tools.report", "figures (paper Figs. 3-5, solve times) and a summary table from MCAP logs"),
    "reach": ("mmpc.tools.reachability", "reachability study: is a goal reachable without contact (IK, many seeds)"),
    "scenarios": ("mmpc.tools.scenarios", "run the paper's eight scenarios through the whole stack; one table beside the paper's"),
}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser_for(argv)
    args = parser.parse_args(argv)
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except MmpcError as exc:
        print(f"mmpc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def build_parser_for(argv: list[str]) -> argparse.ArgumentParser:
    """Build the parser, importing only the module of the subcommand being run."""
    parser = argparse.ArgumentParser(prog="mmpc", description="mmpc: NMPC of a 10-DOF mobile manipulator over zenoh")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        if name == wanted:
            importlib.import_module(module).add_arguments(p)
    return parser


if __name__ == "__main__":
    sys.exit(main())
