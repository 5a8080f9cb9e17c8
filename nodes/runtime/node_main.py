"""Entry point of node processes started by ``mmpc launch`` and the test fixture.

Same as ``mmpc node ...``, but SIGINT/SIGTERM end the process quietly with code 0 from its
first instruction, also while it is still importing (the node runtime installs its own
handlers once it runs).
"""
import signal
import sys


def _early_stop(signum, frame):
    raise SystemExit(0)


signal.signal(signal.SIGINT, _early_stop)
signal.signal(signal.SIGTERM, _early_stop)

if __name__ == "__main__":
    from mmpc.cli import main

    sys.exit(main(["node", *sys.argv[1:]]))
