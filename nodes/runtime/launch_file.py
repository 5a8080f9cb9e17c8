"""Launch files: one YAML file is the whole graph (the router, the nodes and their parameters).

    include: common.yaml            # or a list; relative to this file; merged first, this file on top
    description: scenario 1, lockstep
    robot: mm0                      # keys mmpc/<robot>/... (the ROS 2 namespace /mm0 on the ros2 wire)
    wire: mmpc                      # mmpc (default) | ros2: rmw_zenoh's keys and liveliness (mmpc.msgs.layout)
    ros_domain_id: 0                # ROS_DOMAIN_ID of the ros2 wire (0..232)
    timing: lockstep                # realtime | lockstep
    seed: 1
    scenario: 1                     # an id of launch_configs/scenarios/table1.yaml, or a mapping (below)
    duration_s: 300                 # wall-clock length of the run from when every node is up (--duration overrides)
    stop_on_event: converged        # end the run (exit 0) when a node publishes this event
    router: {mode: start, endpoint: tcp/127.0.0.1:7447}   # or mode: external (an existing router)
    shutdown: {sigint_timeout_s: 5, sigterm_timeout_s: 3}
    nodes:
      plant:                        # instance name; `node:` defaults to it
        params: {physics_dt_s: 0.004}
        restart: on-failure         # never | on-failure
        max_restarts: 2
      planner: {params_files: [planner_fast.yaml], required: true}
      viewer: {enabled: false}      # drop a node an included file declares
      planner1: {node: planner, robot: mm1, scenario: 5}   # another robot's node: its own keys and scenario
    obstacles:                      # world frame; handed to every node whose schema has `obstacles`
      - {name: table, kind: box, center_world_m: [1.0, 0.0, 0.35], size_m: [0.6, 1.2, 0.7], yaw_rad: 0.0}
      - {name: pillar, kind: cylinder, center_world_m: [0.5, 1.0, 0.75], size_m: [0.1, 1.5]}  # r, height
      - {name: ball, kind: sphere, center_world_m: [0.0, -1.0, 1.0], size_m: [0.2]}           # r

Inline scenario: ``scenario: {initial_base_pose: [x, y, yaw], initial_q: [7 rad],
reference_pose_zyx: [x, y, z, a, b, c]}`` (angles may be ``pi/2`` etc.), or ``scenario:
{start_from: 1, reference_pose_zyx: [...]}``: the stored start of a scenario of the table with a
goal of your own. Nodes receive the resolved scenario as a mapping with plain floats and ``id``
(None when inline).

Obstacles (``obstacles:``, :func:`mmpc.model.obstacles.parse_obstacles`; a list, replaced
whole by a file that sets it again, ``[]`` clears it) are written once: the launcher hands the
same list to the plant and the planner (every node type whose parameter schema has an
``obstacles`` field), and refuses ``obstacles`` among a node's own parameters. The file is
refused when an obstacle overlaps the robot at its start (its arm's covering spheres, its base's
boxes: :mod:`mmpc.model.clearance`) or contains the goal position.

Several robots in one graph (launch_configs/two_robots.yaml): a node's ``robot`` (default the
file's) gives its keys ``mmpc/<robot>/...`` and its ``scenario`` (default the file's) its start and
goal; instance names stay unique across the file. The launcher follows every robot's nodes and,
with ``stop_on_event``, ends the run once each robot has published one of the events; a logger
records several robots with its ``robots`` parameter.

A node's parameters apply in this order: its schema's defaults; then, for each launch file in
merge order (included files first), that file's ``params_files`` and then its ``params``;
then ``mmpc launch --set nodes.<name>.params.<key>=...``.

Everything is validated before anything starts: each file on its own (unknown keys, wrong
types name that file), then the merged result (missing fields name the top file), then every
node's parameters against its type's schema from the registry.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from mmpc import config
from mmpc.errors import ConfigError
from mmpc.model.obstacles import Obstacle, parse_obstacles
from mmpc.msgs.topics import check_robot_name
from mmpc.paths import LAUNCH_DIR
from mmpc.runtime import registry
from mmpc.runtime.session import DEFAULT_ROUTER_ENDPOINT

SCENARIO_TABLE = LAUNCH_DIR / "scenarios" / "table1.yaml"
_SCENARIO_FIELDS = {"initial_base_pose": 3, "initial_q": 7, "reference_pose_zyx": 6, "initial_ee_pose_zyx": 6}
_SCENARIO_REQUIRED = ("initial_base_pose", "initial_q", "reference_pose_zyx")


@dataclass
class NodeEntry:
    """One node instance of the graph."""

    node: str | None = None  # node type in the registry (mmpc node --help); default: the instance name
    params: dict[str, Any] = field(default_factory=dict)  # checked against the type's parameter schema
    params_files: list[str] = field(default_factory=list)  # YAML files applied before this file's `params`
    enabled: bool = True  # false: not started (e.g. to drop a node an included file declares)
    required: bool = True  # its failure makes the run fail (non-zero exit) and ends it
    restart: Literal["never", "on-failure"] = "never"
    max_restarts: int = 3  # restarts allowed with restart: on-failure
    restart_backoff_s: float = 0.5  # wait before the first restart; doubled for each next one
    after: list[str] = field(default_factory=list)  # start once these instances are up (liveliness)
    ready_timeout_s: float = 120.0  # how long nodes in `after` may take to come up
    args: list[str] = field(default_factory=list)  # extra `mmpc node` arguments (e.g. [--poll-s, "0.001"])
    env: dict[str, str] = field(default_factory=dict)  # extra environment variables
    identity: str | None = None  # with `security`: the certificate it presents (mmpc certs); default: its type
    robot: str | None = None  # its keys mmpc/<robot>/...; default: the file's `robot` (several robots, one graph)
    scenario: int | dict[str, Any] | None = None  # its scenario (as the file's `scenario`); default: the file's


@dataclass
class SecurityEntry:
    """Two hosts over TLS with mutual authentication and the router's ACL (mmpc.runtime.security)."""

    certs_dir: str  # made by `mmpc certs DIR`; `~` and `$VARS` expanded, relative to the top launch file


@dataclass
class RouterEntry:
    mode: Literal["start", "external"] = "start"  # start `mmpc router`, or use a running router / zenohd
    endpoint: str = DEFAULT_ROUTER_ENDPOINT  # where it listens (start) / where the nodes connect (both)
    ready_timeout_s: float = 10.0  # how long to wait for it to accept connections (and the launcher's session)


@dataclass
class ShutdownEntry:
    sigint_timeout_s: float = 5.0  # after SIGINT, wait this long before SIGTERM
    sigterm_timeout_s: float = 3.0  # after SIGTERM, wait this long before SIGKILL


@dataclass
class LaunchFile:
    nodes: dict[str, NodeEntry]
    description: str = ""
    robot: str = "mm0"
    wire: Literal["mmpc", "ros2"] = "mmpc"  # key layout of every node (mmpc.msgs.layout)
    ros_domain_id: int = 0  # the ros2 wire's domain id, 0..232
    timing: Literal["realtime", "lockstep"] = "realtime"
    seed: int = 0
    scenario: int | dict[str, Any] | None = None
    scenario_table: str | None = None  # scenario table for an id (default launch_configs/scenarios/table1.yaml)
    duration_s: float | None = None  # wall-clock length of the run, s, from when every node is up
    stop_on_event: str | list[str] | None = None  # event name(s) on `events` that end the run successfully
    router: RouterEntry = field(default_factory=RouterEntry)
    shutdown: ShutdownEntry = field(default_factory=ShutdownEntry)
    security: SecurityEntry | None = None  # TLS + ACL (multi-host); None: plain TCP, 127.0.0.1 only
    obstacles: list[dict[str, Any]] | None = None  # boxes, spheres, cylinders in the world (module doc)


@dataclass
class PlannedNode:
    """A node ready to start: its type, validated parameters and supervision policy."""

    name: str
    kind: str
    params: dict[str, Any]  # resolved (defaults applied), JSON-ready
    entry: NodeEntry
    robot: str = "mm0"  # the node's robot (its entry's, else the file's)
    scenario: dict[str, Any] | None = None  # the node's resolved scenario (its entry's, else the file's)


@dataclass
class LaunchPlan:
    path: Path
    spec: LaunchFile
    nodes: list[PlannedNode]
    scenario: dict[str, Any] | None
    files: list[Path]  # the top file and every included file, in merge order
    obstacles: tuple[Obstacle, ...] = ()  # the launch file's obstacles, validated (in every such node's params)

    @property
    def robots(self) -> list[str]:
        """The robots of the graph's nodes, the file's first (one for most files)."""
        out = [self.spec.robot]
        for n in self.nodes:
            if n.robot not in out:
                out.append(n.robot)
        return out

    @property
    def stop_events(self) -> list[str]:
        ev = self.spec.stop_on_event
        return [] if ev is None else [ev] if isinstance(ev, str) else list(ev)


def _read_with_includes(path: Path, stack: tuple[Path, ...] = ()) -> list[tuple[Path, dict]]:
    """``[(file, mapping)]`` in merge order: includes first (depth first), then the file itself."""
    path = path.resolve()
    if path in stack:
        cycle = " -> ".join(p.name for p in (*stack, path))
        raise ConfigError(f"{stack[-1]}: key 'include': include cycle {cycle}")
    data = config.load_yaml(path)
    includes = data.pop("include", [])
    if isinstance(includes, str):
        includes = [includes]
    if not isinstance(includes, list) or not all(isinstance(i, str) for i in includes):
        raise ConfigError(f"{path}: key 'include': expected a file name or a list of file names, got {includes!r}")
    layers: list[tuple[Path, dict]] = []
    for inc in includes:
        target = (path.parent / inc)
        if not target.is_file():
            raise ConfigError(f"{path}: key 'include': file '{inc}' not found (looked for {target})")
        layers += _read_with_includes(target, (*stack, path))
    layers.append((path, data))
    return layers


def load_launch_file(path: str | Path, overrides: dict | None = None) -> LaunchPlan:
    """Read, merge and validate a launch file and every node's parameters (raises ConfigError).

    ``overrides`` (e.g. from ``--set``) is merged last, as a layer named ``--set``.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: launch file not found")
    layers = _read_with_includes(path)
    if overrides:
        layers.append((Path("--set"), overrides))
    for source, data in layers:
        config.from_dict(LaunchFile, data, source=str(source), partial=True)
        if data.get("obstacles") is not None:  # each file's own list, named by its file
            parse_obstacles(data["obstacles"], source=f"{source}: obstacles")
    merged: dict = {}
    for _, data in layers:
        merged = config.deep_merge(merged, data)
    top = str(path.resolve())
    spec: LaunchFile = config.from_dict(LaunchFile, merged, source=top)
    obstacles = parse_obstacles(spec.obstacles, source=f"{top}: obstacles")
    check = lambda cond, key, what: cond or _fail(top, key, what)  # noqa: E731
    try:
        check_robot_name(spec.robot)
    except ConfigError:
        _fail(top, "robot", f"a robot name (letters, digits, '_', '-'), got {spec.robot!r}")
    check(spec.duration_s is None or spec.duration_s > 0, "duration_s", "a duration > 0 s")
    check(0 <= spec.ros_domain_id <= 232, "ros_domain_id", "a ROS domain id 0..232")
    check(spec.wire != "ros2" or spec.security is None, "wire", "mmpc when 'security' is set (the ACL covers mmpc keys only)")
    enabled = {n: e for n, e in spec.nodes.items() if e.enabled}
    check(bool(enabled), "nodes", "at least one enabled node")
    planned = []
    for name, entry in enabled.items():
        check(_valid_instance(name), f"nodes.{name}", "an instance name of letters, digits, '_' or '-'")
        kind = entry.node or name
        if kind not in registry.NODES:
            _fail(top, f"nodes.{name}.node", f"a node type, one of {', '.join(registry.NODES)} (got '{kind}')")
        for other in entry.after:
            check(other in enabled and other != name, f"nodes.{name}.after", f"names of other enabled nodes (got '{other}')")
        check(entry.max_restarts >= 0, f"nodes.{name}.max_restarts", "an integer >= 0")
        check(entry.restart_backoff_s >= 0, f"nodes.{name}.restart_backoff_s", "a time >= 0 s")
        params = _node_params(name, kind, entry, layers, path.resolve(), obstacles)
        if entry.robot is not None:
            try:
                check_robot_name(entry.robot)
            except ConfigError:
                _fail(top, f"nodes.{name}.robot", f"a robot name (letters, digits, '_', '-'), got {entry.robot!r}")
        planned.append(PlannedNode(name, kind, params, entry, entry.robot or spec.robot))
    _check_after_cycles(top, enabled)
    scenario = resolve_scenario(spec.scenario, spec.scenario_table, top)
    for n in planned:
        n.scenario = scenario if n.entry.scenario is None else resolve_scenario(n.entry.scenario, spec.scenario_table, top)
    if obstacles:
        _check_obstacles_leave_room(top, obstacles, planned, scenario)
    plan = LaunchPlan(path.resolve(), spec, planned, scenario, [p for p, _ in layers if str(p) != "--set"], obstacles)
    check_shared_settings(plan)
    return plan


# Settings two nodes of a graph must agree on, as (node type, parameter path) pairs: the plant
# steps the planner's control period and checks the constraints the NMPC imposes
# (nodes/plant/README.md); it draws the sensor noise the estimator's filter weighs with.
SHARED_SETTINGS: tuple[tuple[tuple[str, str], tuple[str, str]], ...] = (
    (("plant", "tau_s"), ("planner", "nmpc.tau_s")),
    (("plant", "ee_box_lower_m"), ("planner", "nmpc.ee_box_lower_m")),
    (("plant", "ee_box_upper_m"), ("planner", "nmpc.ee_box_upper_m")),
    (("plant", "manipulability_min"), ("planner", "nmpc.eps_manipulability")),
    (("plant", "noise"), ("estimator", "noise")),
)


def _get(params: dict, path: str) -> Any:
    value: Any = params
    for k in path.split("."):
        value = value.get(k) if isinstance(value, dict) else None
    return value


def check_shared_settings(plan: LaunchPlan) -> None:
    """ConfigError when two nodes of the graph disagree on a setting they share (SHARED_SETTINGS);
    every :func:`load_launch_file` runs it, so every launch (``mmpc launch``, ``mmpc scenarios``) is checked."""
    by_kind: dict[str, list] = {}
    for n in plan.nodes:
        by_kind.setdefault(n.kind, []).append(n)
    for (kind_a, key_a), (kind_b, key_b) in SHARED_SETTINGS:
        for a in by_kind.get(kind_a, []):
            for b in by_kind.get(kind_b, []):
                va, vb = _get(a.params, key_a), _get(b.params, key_b)
                if va is None:  # e.g. the plant's box check is off: nothing to agree on
                    continue
                if not _same(va, vb):
                    raise ConfigError(
                        f"{plan.path}: key 'nodes.{a.name}.params.{key_a}': expected the {kind_b}'s "
                        f"nodes.{b.name}.params.{key_b} = {vb!r}, got {va!r} "
                        "(set both, e.g. through the anchors of launch_configs/common.yaml)")


def _same(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    try:
        return math.isclose(float(a), float(b), rel_tol=1e-12, abs_tol=0.0)
    except (TypeError, ValueError):
        return a == b


def _check_obstacles_leave_room(top: str, obstacles: tuple[Obstacle, ...], planned: list[PlannedNode],
                                scenario: dict[str, Any] | None) -> None:
    """Refuse obstacles that overlap the robot at its start or contain the goal (mmpc.model.clearance).

    The start is the plant's (the launch scenario's, else its params' pose and q, else its params'
    Table 1 scenario), the goal the planner's (its params' goal, else the launch scenario's
    reference, else its params' Table 1 scenario)."""
    from mmpc.model.clearance import obstacle_set_problem
    from mmpc.model.scenarios import resolve_goal, resolve_start
    from mmpc.model.variants import DEFAULT_VARIANT

    params = {n.kind: n.params for n in planned}
    plant, planner = params.get("plant"), params.get("planner")
    variant = (plant or planner or {}).get("variant") or (scenario or {}).get("robot_variant") or DEFAULT_VARIANT
    start = goal = None  # as the nodes resolve them (mmpc.model.scenarios): one rule
    sc = scenario or {}
    if plant is not None or ("initial_base_pose" in sc and "initial_q" in sc):
        plant = plant or {}
        start = resolve_start(scenario, plant.get("initial_base_pose"), plant.get("initial_q"),
                              int(plant.get("scenario", 1)), variant, who=f"{top}: plant")
    if planner is not None or "reference_pose_zyx" in sc:
        planner = planner or {}
        g = planner.get("goal") or {}
        goal = resolve_goal(scenario, g.get("p_world_m"), g.get("zyx_rad", (0.0, 0.0, 0.0)),
                            int(planner.get("scenario", 1)), variant, who=f"{top}: planner")[0]
    if start is not None:
        problem = obstacle_set_problem(obstacles, variant, base_pose=start[0], q=start[1], where="the robot's start")
        if problem:
            raise ConfigError(f"{top}: key 'obstacles': {problem}")
    if goal is not None:
        problem = obstacle_set_problem(obstacles, variant, p_world_goal=goal)
        if problem:
            raise ConfigError(f"{top}: key 'obstacles': {problem}")


def _fail(source: str, key: str, expected: str):
    raise ConfigError(f"{source}: key '{key}': expected {expected}")


def _valid_instance(name: str) -> bool:
    return bool(name) and all(c.isalnum() or c in "_-" for c in name)


def _node_params(name: str, kind: str, entry: NodeEntry, layers: list[tuple[Path, dict]], top: Path,
                 obstacles: tuple[Obstacle, ...] = ()) -> dict:
    cls = registry.params_class(kind)
    prefix = f"nodes.{name}.params."
    param_layers: list[tuple[str, dict, str]] = []
    for source, data in layers:  # per launch file, in merge order: its params_files, then its params
        node = (data.get("nodes") or {}).get(name) or {}
        for f in node.get("params_files") or []:
            fpath = source.parent / f
            param_layers.append((str(fpath), config.load_yaml(fpath), ""))
        if isinstance(node.get("params"), dict):
            param_layers.append((str(source), node["params"], prefix))
    merged: dict = {}
    for layer_source, data, pre in param_layers:
        config.from_dict(cls, data, source=layer_source, prefix=pre, partial=True)
        if "obstacles" in data:
            raise ConfigError(f"{layer_source}: key '{pre}obstacles': write obstacles once, in the launch file's "
                              "top-level 'obstacles:' section (the launcher hands them to every node that uses them)")
        merged = config.deep_merge(merged, data)
    if any(f.name == "obstacles" for f in dataclasses.fields(cls)):  # one source: the launch file's list
        merged["obstacles"] = [o.as_dict() for o in obstacles]
    params = config.from_dict(cls, merged, source=str(top), prefix=prefix)
    return config.to_dict(params)


def _check_after_cycles(top: str, nodes: dict[str, NodeEntry]) -> None:
    state: dict[str, int] = {}

    def visit(n: str, path: list[str]) -> None:
        if state.get(n) == 1:
            _fail(top, f"nodes.{n}.after", f"no cycle of 'after' ({' -> '.join(path + [n])})")
        if state.get(n) == 2:
            return
        state[n] = 1
        for m in nodes[n].after:
            visit(m, path + [n])
        state[n] = 2

    for n in nodes:
        visit(n, [])


def start_order(plan: LaunchPlan) -> list[PlannedNode]:
    """Nodes in file order, each after the nodes it names in ``after``."""
    by_name = {n.name: n for n in plan.nodes}
    out: list[PlannedNode] = []

    def add(n: PlannedNode) -> None:
        if n in out:
            return
        for m in n.entry.after:
            add(by_name[m])
        out.append(n)

    for n in plan.nodes:
        add(n)
    return out


def resolve_scenario(value: int | dict | None, table: str | None, source: str) -> dict[str, Any] | None:
    """The scenario as plain floats: ``{id, robot_variant, initial_base_pose, initial_q, reference_pose_zyx, ...}``."""
    from mmpc.model.scenarios import parse_number  # the model's reading of numbers like pi/2

    if value is None:
        return None
    if isinstance(value, bool):
        _fail(source, "scenario", f"a scenario id or a mapping, got {value!r}")
    if isinstance(value, int):
        from mmpc.model.scenarios import load_scenarios

        table_path = Path(table) if table else SCENARIO_TABLE
        if not table_path.is_absolute():
            table_path = (Path(source).parent / table_path) if table else table_path
        scenarios = load_scenarios(table_path)
        if value not in scenarios:
            _fail(source, "scenario", f"one of the ids {sorted(scenarios)} of {table_path}, got {value}")
        s = scenarios[value]
        out: dict[str, Any] = {"id": value, "robot_variant": s.robot_variant}
        for k in _SCENARIO_FIELDS:
            out[k] = [float(x) for x in getattr(s, k)]
        return out
    out = {"id": None, "robot_variant": value.get("robot_variant")}
    for k in value:
        if k not in _SCENARIO_FIELDS and k not in ("robot_variant", "start_from"):
            raise ConfigError(f"{source}: unknown key 'scenario.{k}' "
                              f"(expected one of: {', '.join(_SCENARIO_FIELDS)}, robot_variant, start_from)")
    if "start_from" in value:  # a stored start of the table, a goal of the file's own
        start_from = value["start_from"]
        if not isinstance(start_from, int) or isinstance(start_from, bool):
            _fail(source, "scenario.start_from", f"a scenario id of the table, got {start_from!r}")
        for k in ("initial_base_pose", "initial_q", "initial_ee_pose_zyx"):
            if k in value:
                raise ConfigError(f"{source}: key 'scenario.{k}': give either start_from or the start itself, not both")
        stored = resolve_scenario(start_from, table, source)
        assert stored is not None  # an int resolves to a scenario or raises
        value = {**{k: stored[k] for k in ("initial_base_pose", "initial_q", "initial_ee_pose_zyx")},
                 "robot_variant": stored["robot_variant"], **value}
        out.update(start_from=start_from, robot_variant=value.get("robot_variant"))
        del value["start_from"]
    for k in _SCENARIO_REQUIRED:
        if k not in value:
            raise ConfigError(f"{source}: missing key 'scenario.{k}' (expected a list of {_SCENARIO_FIELDS[k]} numbers)")
    for k, n in _SCENARIO_FIELDS.items():
        if k not in value:
            continue
        seq = value[k]
        if not isinstance(seq, list) or len(seq) != n:
            _fail(source, f"scenario.{k}", f"a list of {n} numbers, got {seq!r}")
        out[k] = [parse_number(x, f"{source}: key 'scenario.{k}[{i}]'") for i, x in enumerate(seq)]
    return out
