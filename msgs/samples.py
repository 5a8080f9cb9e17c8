"""Random and example messages of any type, for tests and benchmarks (never used by nodes)."""
from __future__ import annotations

from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype

from mmpc.msgs import codec

_INT_RANGES = {
    "byte": (0, 127), "char": (0, 127), "int8": (-128, 127), "uint8": (0, 255),
    "int16": (-(2**15), 2**15 - 1), "uint16": (0, 2**16 - 1),
    "int32": (-(2**31), 2**31 - 1), "uint32": (0, 2**32 - 1),
    "int64": (-(2**63), 2**63 - 1), "uint64": (0, 2**64 - 1),
}


def _random_base(name: str, rng: np.random.Generator) -> Any:
    if name in ("string", "wstring"):
        return "".join(rng.choice(list("abcxyz_/ 0123456789")) for _ in range(int(rng.integers(0, 12))))
    if name == "bool":
        return bool(rng.integers(0, 2))
    if name.startswith("float"):
        value = float(rng.normal(0.0, 10.0))
        return float(np.float32(value)) if name == "float32" else value
    lo, hi = _INT_RANGES[name]
    return int(rng.integers(lo, hi, endpoint=True, dtype=np.uint64 if lo == 0 else np.int64))


def _random_of(node: tuple, rng: np.random.Generator) -> Any:
    kind, detail = node
    if kind == Nodetype.BASE:
        return _random_base(detail[0], rng)
    if kind == Nodetype.NAME:
        return random_message(detail, rng)
    sub, count = detail
    n = count if kind == Nodetype.ARRAY else int(rng.integers(0, 4 if count == 0 else count + 1))
    items = [_random_of(sub, rng) for _ in range(n)]
    if sub[0] == Nodetype.BASE and sub[1][0] in codec._NUMPY_DTYPES:
        return np.asarray(items, dtype=codec._NUMPY_DTYPES[sub[1][0]]).reshape(n)
    return items


def random_message(typename: str, rng: np.random.Generator | None = None) -> Any:
    """A message of ``typename`` with every field random (finite floats, sequences of 0-3 items)."""
    rng = np.random.default_rng() if rng is None else rng
    _, fdefs = codec.TYPESTORE.fielddefs[typename]
    return codec.msg_class(typename)(**{name: _random_of(node, rng) for name, node in fdefs})
