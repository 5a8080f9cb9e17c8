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
from mmpc.config import load_yaml
from mmpc.errors import ConfigError
from mmpc.model.pose import rot_zyx
from mmpc.model.variants import DEFAULT_VARIANT, VARIANTS
from mmpc.paths import LAUNCH_DIR

__all__ = ["Scenario", "load_scenarios", "scenario_file", "parse_number", "format_angle", "resolve_start", "resolve_goal"]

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
    doc = load_yaml(path)
    if set(doc) != {"robot_variant", "scenarios"}:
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


# --------------------------------------------------------------------------- one resolution of a node's scenario
def _table_scenario(launch_scenario: dict | None, scenario: int, variant: str, who: str) -> Scenario:
    """Table 1's scenario: the launch scenario's ``id`` (or ``scenario``), else the node's own ``scenario``."""
    sc = launch_scenario or {}
    number = int(sc.get("id", sc.get("scenario", scenario)))
    scenarios = load_scenarios(variant=variant)
    if number not in scenarios:
        raise ConfigError(f"{who}: unknown scenario {number} (expected one of {sorted(scenarios)})")
    return scenarios[number]


def resolve_start(launch_scenario: dict | None, initial_base_pose, initial_q, scenario: int,
                  variant: str = DEFAULT_VARIANT, who: str = "plant") -> tuple[tuple[float, float, float], tuple[float, ...]]:
    """Where the robot starts, (x_m, y_m, yaw_rad) and q (rad): the launch file's scenario, else the
    node's own pose and q, else Table 1's scenario (the launch scenario's id, else ``scenario``)."""
    sc = {k: v for k, v in (launch_scenario or {}).items() if v is not None}
    if "initial_base_pose" in sc and "initial_q" in sc:
        pose, q = sc["initial_base_pose"], sc["initial_q"]
    elif initial_base_pose is not None:
        pose, q = initial_base_pose, initial_q
    else:
        s = _table_scenario(sc, scenario, variant, who)
        pose, q = s.initial_base_pose, s.initial_q
    x, y, yaw = (float(v) for v in pose)
    return (x, y, yaw), tuple(float(v) for v in q)


def resolve_goal(launch_scenario: dict | None, goal_p_world_m, goal_zyx_rad, scenario: int,
                 variant: str = DEFAULT_VARIANT, who: str = "planner param 'scenario'") -> tuple[np.ndarray, np.ndarray, str]:
    """The first goal of ``ee_link``, (p_world_ee m, R_world_ee, where it came from): the node's own
    goal, else the launch file's scenario reference, else Table 1's scenario's."""
    if goal_p_world_m is not None:
        return np.asarray(goal_p_world_m, float), rot_zyx(*goal_zyx_rad), "params goal"
    sc = {k: v for k, v in (launch_scenario or {}).items() if v is not None}
    if "reference_pose_zyx" in sc:
        pose = [parse_number(v, "scenario.reference_pose_zyx") for v in sc["reference_pose_zyx"]]
        if len(pose) != 6:
            raise ConfigError(f"launch scenario: reference_pose_zyx has {len(pose)} numbers (expected 6)")
        return np.asarray(pose[:3], float), rot_zyx(*pose[3:]), f"launch scenario {sc.get('id', '')}".strip()
    s = _table_scenario(sc, scenario, variant, who)
    return s.p_ref, s.R_ref, f"scenario {s.id}"
