"""The eight scenarios of the paper's Table 1, with the initial configuration stored for each.

    scenarios = load_scenarios()                 # launch_configs/scenarios/table1.yaml
    s = scenarios[1]
    s.initial_base_pose, s.initial_q             # where every run starts
    s.p_ref, s.R_ref                             # the reference pose

File format (written by ``python -m mmpc.tools.initial_configs``)::

    robot_variant: paper            # the URDF variant the configurations were found for
    scenarios:
      1:
        initial_ee_pose_zyx: [2, 0, 1.42, 0, 0, 0]   # x_m, y_m, z_m, a, b, c (rad), R = Rz(a) Ry(b) Rx(c)
        reference_pose_zyx: [0, 0, 0.5, pi, 0, 0]
        initial_base_pose: [x_m, y_m, yaw_rad]
        initial_q: [q1, ..., q7]                     # rad
        initial_manipulability: 4.7e-06              # det(J J^T) at initial_q (information)

Numbers are YAML floats (shortest repr that round-trips, i.e. exact doubles) or, for
angles, the exact expressions ``pi``, ``-pi``, ``pi/2``, ``2*pi/3``, ``-pi/4`` ... (a
rational multiple of pi, evaluated as ``k * math.pi / n``).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from mmpc.errors import ConfigError
from mmpc.model.pose import rot_zyx
from mmpc.model.variants import DEFAULT_VARIANT, VARIANTS
from mmpc.paths import LAUNCH_DIR

__all__ = ["Scenario", "load_scenarios", "scenario_file", "parse_number", "format_angle"]

SCENARIO_DIR = LAUNCH_DIR / "scenarios"
_FIELDS = {"initial_ee_pose_zyx": 6, "reference_pose_zyx": 6, "initial_base_pose": 3, "initial_q": 7}
_OPTIONAL = {"initial_manipulability"}
_PI_EXPR = re.compile(r"^\s*([+-])?\s*(?:(\d+(?:\.\d*)?)\s*\*\s*)?pi\s*(?:/\s*(\d+(?:\.\d*)?))?\s*$")


def scenario_file(variant: str = DEFAULT_VARIANT) -> Path:
    """``table1.yaml`` for the paper variant, ``table1_<variant>.yaml`` otherwise."""
    return SCENARIO_DIR / ("table1.yaml" if variant == "paper" else f"table1_{variant}.yaml")


def parse_number(value, where: str) -> float:
    """A YAML number, or a rational multiple of pi written as ``[-][k*]pi[/n]``; finite."""
    if isinstance(value, bool):
        raise ConfigError(f"{where}: expected a number or an expression like pi/2, got {value!r}")
    if isinstance(value, (int, float)):
        x = float(value)
    elif isinstance(value, str) and (m := _PI_EXPR.match(value)):
        sign, k, n = m.groups()
        x = (-1.0 if sign == "-" else 1.0) * float(k or 1) * math.pi / float(n or 1)
    else:
        raise ConfigError(f"{where}: expected a number or an expression like pi/2, got {value!r}")
    if not math.isfinite(x):
        raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    return x


def format_angle(x: float) -> float | str:
    """The exact expression (``pi/2``, ``-pi``) when x is k pi / n for small k, n; else x."""
    for n in (1, 2, 3, 4, 6):
        k = x * n / math.pi
        if k != 0 and abs(k - round(k)) < 1e-15 and abs(round(k)) <= 12:
            k = int(round(k))
            text = ("-" if k < 0 else "") + (f"{abs(k)}*" if abs(k) != 1 else "") + "pi" + (f"/{n}" if n != 1 else "")
            if parse_number(text, "format_angle") == x:
                return text
    return float(x)


@dataclass(frozen=True)
class Scenario:
    """One row of Table 1 plus the stored start; arrays in SI units, angles in rad."""
    id: int
    robot_variant: str
    initial_ee_pose_zyx: np.ndarray   # (6,) x, y, z (m), a, b, c (rad), R = Rz(a) Ry(b) Rx(c)
    reference_pose_zyx: np.ndarray    # (6,)
    initial_base_pose: np.ndarray     # (3,) x_m, y_m, yaw_rad
    initial_q: np.ndarray             # (7,) rad
    initial_manipulability: float | None = None

    @property
    def p_ref(self) -> np.ndarray:
        return self.reference_pose_zyx[:3].copy()

    @property
    def R_ref(self) -> np.ndarray:
        return rot_zyx(*self.reference_pose_zyx[3:])

    @property
    def p_init(self) -> np.ndarray:
        return self.initial_ee_pose_zyx[:3].copy()

    @property
    def R_init(self) -> np.ndarray:
        return rot_zyx(*self.initial_ee_pose_zyx[3:])


def load_scenarios(path: str | Path | None = None, variant: str = DEFAULT_VARIANT) -> dict[int, Scenario]:
    """Read the scenario table (default: the stored one of ``variant``); ConfigError on a bad file."""
    path = Path(path) if path is not None else scenario_file(variant)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the scenario file ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    if not isinstance(doc, dict) or set(doc) != {"robot_variant", "scenarios"}:
        keys = sorted(doc) if isinstance(doc, dict) else type(doc).__name__
        raise ConfigError(f"{path}: expected exactly the keys robot_variant and scenarios, got {keys}")
    robot_variant = doc["robot_variant"]
    if robot_variant not in VARIANTS:
        raise ConfigError(f"{path}: robot_variant: expected one of {', '.join(VARIANTS)}, got {robot_variant!r}")
    table = doc["scenarios"]
    if not isinstance(table, dict) or not table:
        raise ConfigError(f"{path}: scenarios: expected a mapping id -> scenario, got {type(table).__name__}")
    out: dict[int, Scenario] = {}
    for sid, entry in table.items():
        where = f"{path}: scenarios.{sid}"
        if not isinstance(sid, int) or isinstance(sid, bool):
            raise ConfigError(f"{where}: expected an integer scenario id")
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}: expected a mapping with keys {', '.join(_FIELDS)}")
        missing, unknown = set(_FIELDS) - set(entry), set(entry) - set(_FIELDS) - _OPTIONAL
        if missing or unknown:
            raise ConfigError(f"{where}: missing keys {sorted(missing)}, unknown keys {sorted(unknown)}"
                              if missing and unknown else
                              f"{where}: missing keys {sorted(missing)}" if missing else
                              f"{where}: unknown keys {sorted(unknown)}")
        values = {}
        for key, n in _FIELDS.items():
            seq = entry[key]
            if not isinstance(seq, list) or len(seq) != n:
                raise ConfigError(f"{where}.{key}: expected a list of {n} numbers, got {seq!r}")
            values[key] = np.array([parse_number(v, f"{where}.{key}[{i}]") for i, v in enumerate(seq)])
        m = entry.get("initial_manipulability")
        out[sid] = Scenario(id=sid, robot_variant=robot_variant,
                            initial_manipulability=None if m is None else parse_number(m, f"{where}.initial_manipulability"),
                            **values)
    return dict(sorted(out.items()))
