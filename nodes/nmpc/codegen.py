"""Compile CasADi functions to C once and cache the shared library on disk.

    funcs, info = compile_functions("mmpc_stage", [dyn_fn, sing_fn])
    funcs["mmpc_dyn"](x, u, tau)      # a casadi.external, same signature, with exact Jacobians

Each function is generated together with its Jacobian (``jac_<name>``, found by
``casadi.external``), so MX expressions built from the externals differentiate exactly
(``jacobians=False``: the functions alone, for numeric calls such as the controller's checks).
The cache key is a hash of the generated C source, the optimisation level, the compiler and
the CasADi version: the same problem is compiled once per machine, a changed model or URDF
compiles anew. Cache directory: ``$MMPC_CACHE_DIR``, else ``~/.cache/mmpc``. Concurrent
builds are safe (compile to a temporary name, then an atomic rename).

Nothing here runs inside a control loop: solvers call it from their constructor.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import casadi as ca

from mmpc.errors import SolverError

__all__ = ["cache_dir", "compile_functions", "CompileInfo", "compiler"]


@dataclass(frozen=True)
class CompileInfo:
    library: Path | None     # the shared library used (None: not compiled)
    cached: bool             # found in the cache (no compiler run)
    compile_time_s: float    # wall time of the compiler run (0 when cached)
    source_bytes: int


def cache_dir() -> Path:
    """``$MMPC_CACHE_DIR`` or ``~/.cache/mmpc`` (created on demand)."""
    d = Path(os.environ.get("MMPC_CACHE_DIR") or Path.home() / ".cache" / "mmpc")
    d.mkdir(parents=True, exist_ok=True)
    return d


@lru_cache(maxsize=None)
def compiler() -> tuple[str, str] | None:
    """(path, version line) of the C compiler ($CC, else gcc, else cc), or None if there is none."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and (path := shutil.which(name)):
            try:
                out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30).stdout
            except (OSError, subprocess.SubprocessError):
                continue
            return path, (out.splitlines() or [""])[0]
    return None


def compile_functions(name: str, functions: list[ca.Function], opt_level: str = "-O1", jacobians: bool = True
                      ) -> tuple[dict[str, ca.Function], CompileInfo]:
    """Generate C for ``functions`` (and, with ``jacobians``, their Jacobians), compile once, load as externals."""
    cc = compiler()
    if cc is None:
        raise SolverError("codegen: no C compiler found ($CC, gcc, cc); install gcc or set NmpcConfig.codegen=False")
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in functions:
        cg.add(f)
        if jacobians:
            cg.add(f.jacobian())
    source = cg.dump()
    key = hashlib.sha256("\n".join([source, opt_level, cc[1], ca.__version__]).encode()).hexdigest()[:16]  # type: ignore[attr-defined]  # stubs omit __version__
    library = cache_dir() / f"{name}_{key}.so"
    cached = library.exists()
    compile_time_s = 0.0
    if not cached:
        with tempfile.TemporaryDirectory(dir=cache_dir(), prefix=f".{name}_") as tmp:
            c_file = Path(tmp) / f"{name}.c"
            c_file.write_text(source)
            tmp_lib = Path(tmp) / f"{name}.so"
            t0 = time.perf_counter()
            run = subprocess.run([cc[0], "-fPIC", "-shared", opt_level, str(c_file), "-o", str(tmp_lib), "-lm"],
                                 capture_output=True, text=True)
            compile_time_s = time.perf_counter() - t0
            if run.returncode != 0:
                raise SolverError(f"codegen: {cc[0]} failed on {name}.c: {(run.stderr.strip().splitlines() or ['?'])[-1]}")
            os.replace(tmp_lib, library)
    externals = {f.name(): ca.external(f.name(), str(library)) for f in functions}
    return externals, CompileInfo(library, cached, compile_time_s, len(source))
