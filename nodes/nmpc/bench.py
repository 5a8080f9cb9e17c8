"""The name the ``mmpc bench`` dispatcher (mmpc.tools.bench) imports for its default suite.

The OCP benchmark itself lives with the other benchmarks: :mod:`mmpc.tools.bench_ocp`.
"""
from mmpc.tools.bench_ocp import add_arguments, run

__all__ = ["add_arguments", "run"]
