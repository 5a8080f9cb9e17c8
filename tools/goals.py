"""Seeded sets of random end-effector goals, each from a Table 1 start, kept when reachable.

    python -m mmpc.tools.goals --seed 1 --count 60               # launch_configs/goals/random_1.yaml
    python -m mmpc.tools.goals --seed 1 --count 60 --variant pedestal
    python -m mmpc.tools.goals --recheck launch_configs/goals/random_1.yaml   # the study again on a set's goals

A goal is drawn as follows (``sample_goal``), with one seeded generator for the whole set:

- its start: a Table 1 scenario, uniform over the eight (its stored base pose and q);
- its position: uniform in the end-effector box the OCP imposes on its stages (the box of
  launch_configs/common.yaml backed off by its margins, ``NmpcConfig.ee_box_backed_off_m``:
  x, y in [-2.987, 2.987], z in [0.42, 1.423] m), and within ``MAX_XY_FROM_START_M`` (3 m) of
  the start's end effector in the ground plane, so that the base (0.076 m/s along one axis at
  most) can make it well inside the 180 s a run gets (Table 1's goals are 2 to 2.83 m away);
- its orientation: uniform on SO(3) (a uniform unit quaternion, Shoemake's method): no
  preferred tool direction, so the set also tests the tool pointing up, sideways and down.

It is kept only when the reachability study (``mmpc.tools.reachability``: the IK on the
OCP's covering spheres kept the OCP's own margin off the body and the floor, ``ocp_margin_m``,
verified with the exact shapes, det(J J^T) >= the OCP's threshold)
finds a contact-free pose reaching it, with up to ``seeds_per_goal`` random starts (15; it stops
at the first verified hit: a goal of Table 1 that is reachable is found by 70 to 100 % of the
starts, so a reachable goal is rarely missed, and a missed one only makes the set conservative).
The study's verdict and pose are stored with each goal. A second set,
``random_<seed>_kinematic.yaml``, keeps every candidate reachable without the contact
constraints (the paper's notion; ``kinematic_seeds`` = 10 starts for a goal not found
contact-free), each marked with its contact-free verdict.

File format (``GoalSet.load``)::

    variant: paper
    seed: 1
    ...                                  # how the set was drawn (information)
    goals:
      - id: 1
        start_scenario: 4                # Table 1 scenario: the start (base pose, q)
        p_world_m: [x, y, z]
        zyx_rad: [a, b, c]               # R = Rz(a) Ry(b) Rx(c), Table 1's convention
        contact_free: true               # the study's verdicts
        reach: {seeds: 3, base_pose: [...], q: [...], manipulability: ..., min_clearance_m: ..., ...}
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from mmpc.config import load_yaml
from mmpc.errors import ConfigError
from mmpc.model.pose import rot_from_quat, zyx_from_rot
from mmpc.model.variants import VARIANTS, check_variant
from mmpc.paths import LAUNCH_DIR

__all__ = ["GOALS_DIR", "MAX_XY_FROM_START_M", "Goal", "GoalSet", "goal_box_m", "ocp_margin_m", "shipped_nmpc_config",
           "random_rotation", "sample_goal", "generate", "recheck", "goal_file"]

GOALS_DIR = LAUNCH_DIR / "goals"
MAX_XY_FROM_START_M = 3.0
DEFAULT_SEEDS_PER_GOAL = 15
DEFAULT_KINEMATIC_SEEDS = 10


@dataclass(frozen=True)
class Goal:
    """One goal of a set: where the robot starts (a Table 1 scenario) and the pose to reach."""

    id: int
    start_scenario: int
    p_world_m: tuple[float, float, float]
    zyx_rad: tuple[float, float, float]
    contact_free: bool | None = None
    kinematic: bool | None = None
    reach: dict = field(default_factory=dict, compare=False)

    def as_dict(self) -> dict:
        d = {"id": self.id, "start_scenario": self.start_scenario, "p_world_m": [float(v) for v in self.p_world_m],
             "zyx_rad": [float(v) for v in self.zyx_rad]}
        if self.contact_free is not None:
            d["contact_free"] = self.contact_free
        if self.kinematic is not None:
            d["kinematic"] = self.kinematic
        if self.reach:
            d["reach"] = self.reach
        return d


@dataclass
class GoalSet:
    """A goal file: the variant, how the set was drawn, the goals."""

    variant: str
    goals: list[Goal]
    info: dict = field(default_factory=dict)
    path: Path | None = None

    @classmethod
    def load(cls, path: str | Path) -> "GoalSet":
        from mmpc.model.scenarios import parse_number

        path = Path(path)
        doc = load_yaml(path)
        if not isinstance(doc.get("goals"), list) or not doc["goals"]:
            raise ConfigError(f"{path}: expected a mapping with a non-empty list 'goals'")
        variant = doc.get("variant", "paper")
        try:
            check_variant(variant)
        except Exception:  # noqa: BLE001 - one message naming the file
            raise ConfigError(f"{path}: variant: expected one of {', '.join(VARIANTS)}, got {variant!r}") from None
        goals, ids = [], set()
        for i, g in enumerate(doc["goals"]):
            where = f"{path}: goals[{i}]"
            if not isinstance(g, dict):
                raise ConfigError(f"{where}: expected a mapping with id, start_scenario, p_world_m, zyx_rad")
            for key, n in (("p_world_m", 3), ("zyx_rad", 3)):
                if not isinstance(g.get(key), list) or len(g[key]) != n:
                    raise ConfigError(f"{where}.{key}: expected a list of {n} numbers, got {g.get(key)!r}")
            gid, sid = g.get("id", i + 1), g.get("start_scenario")
            if not isinstance(gid, int) or gid in ids:
                raise ConfigError(f"{where}.id: expected a unique integer, got {gid!r}")
            if not isinstance(sid, int) or not 1 <= sid <= 8:
                raise ConfigError(f"{where}.start_scenario: expected a Table 1 scenario id 1..8, got {sid!r}")
            ids.add(gid)
            px, py, pz = (parse_number(v, f"{where}.p_world_m") for v in g["p_world_m"])  # 3: checked above
            yaw, pitch, roll = (parse_number(v, f"{where}.zyx_rad") for v in g["zyx_rad"])
            goals.append(Goal(gid, sid, (px, py, pz), (yaw, pitch, roll),
                              g.get("contact_free"), g.get("kinematic"), g.get("reach") or {}))
        info = {k: v for k, v in doc.items() if k not in ("variant", "goals")}
        return cls(variant, goals, info, path)

    def write(self, path: str | Path, header: str = "") -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = {"variant": self.variant, **self.info, "goals": [g.as_dict() for g in self.goals]}
        body = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=140)
        path.write_text("".join(f"# {line}\n" if line else "#\n" for line in header.splitlines()) + body)
        self.path = path
        return path


def goal_file(seed: int, variant: str = "paper", kinematic: bool = False) -> Path:
    """``launch_configs/goals/random_<seed>[_<variant>][_kinematic].yaml``."""
    stem = f"random_{seed}" + ("" if variant == "paper" else f"_{variant}") + ("_kinematic" if kinematic else "")
    return GOALS_DIR / f"{stem}.yaml"


# --------------------------------------------------------------------------- drawing
def shipped_nmpc_config():
    """The planner's ``NmpcConfig`` of the shipped launch files (launch_configs/common.yaml through
    scenario_1.yaml): the OCP the goals are run against."""
    from mmpc import config
    from mmpc.nmpc.config import NmpcConfig
    from mmpc.runtime.launch_file import load_launch_file

    plan = load_launch_file(LAUNCH_DIR / "scenario_1.yaml")
    planner = next(n for n in plan.nodes if n.kind == "planner")
    return config.from_dict(NmpcConfig, planner.params.get("nmpc") or {}, source=str(plan.path),
                            prefix="nodes.planner.params.nmpc.")


def goal_box_m() -> tuple[np.ndarray, np.ndarray]:
    """The box the OCP imposes on its stages: ``NmpcConfig.ee_box_backed_off_m`` of the shipped files."""
    return shipped_nmpc_config().ee_box_backed_off_m


def ocp_margin_m() -> float:
    """The clearance the OCP's collision rows keep beyond the covering spheres from the robot's own
    body and the floor (``collision_self_margin_m`` of the shipped files): the study's margin, so
    that a kept goal has a pose inside the OCP's own constraint set, not only off the exact shapes."""
    return float(shipped_nmpc_config().collision_self_margin_m)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation uniform on SO(3): a uniform unit quaternion (Shoemake 1992)."""
    u1, u2, u3 = rng.uniform(0.0, 1.0, 3)
    a, b = math.sqrt(1 - u1), math.sqrt(u1)
    quat_xyzw = [a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2),
                 b * math.sin(2 * math.pi * u3), b * math.cos(2 * math.pi * u3)]
    return rot_from_quat(quat_xyzw)


def sample_goal(rng: np.random.Generator, starts: dict, box: tuple[np.ndarray, np.ndarray],
                max_xy_m: float = MAX_XY_FROM_START_M) -> tuple[int, np.ndarray, np.ndarray]:
    """(start scenario id, p_world_m, zyx_rad) drawn as the module doc says."""
    lo, hi = (np.asarray(v, float) for v in box)
    sid = int(rng.choice(sorted(starts)))
    start_xy = starts[sid].p_init[:2]
    while True:
        p = rng.uniform(lo, hi)
        if np.linalg.norm(p[:2] - start_xy) <= max_xy_m:
            break
    return sid, p, zyx_from_rot(random_rotation(rng))


def _reach_record(r) -> dict:
    pose = r.best if r.found else r.closest
    rec = {"seeds": r.seeds, "hits": r.hits, "inflation_m": r.inflation_m}
    if pose is not None:
        rec.update({"position_error_m": float(f"{pose.position_error_m:.3g}"),
                    "orientation_error": float(f"{pose.orientation_error:.3g}"),
                    "base_pose": [round(v, 6) for v in pose.base_pose], "q": [round(v, 6) for v in pose.q],
                    "manipulability": float(f"{pose.manipulability:.4g}"),
                    "min_clearance_m": round(pose.min_clearance_m, 4), "closest_pair": pose.closest_pair,
                    "at_limits": pose.at_limits})
        if pose.contacts:
            rec["contacts"] = pose.contacts[:3]
    return rec


def generate(variant: str = "paper", count: int = 60, seed: int = 1, seeds_per_goal: int = DEFAULT_SEEDS_PER_GOAL,
             max_candidates: int = 1000, kinematic_seeds: int = DEFAULT_KINEMATIC_SEEDS, margin_m: float | None = None,
             progress=None) -> tuple[GoalSet, GoalSet]:
    """(the contact-free set of ``count`` goals, the set reachable without contact constraints);
    ``margin_m``: the study's clearance beyond the spheres (default the OCP's, ``ocp_margin_m``)."""
    from mmpc.model.scenarios import load_scenarios
    from mmpc.tools.reachability import ReachabilityStudy

    rng = np.random.default_rng(seed)
    starts = load_scenarios(variant=variant)
    box = goal_box_m()
    margin_m = ocp_margin_m() if margin_m is None else float(margin_m)
    free = ReachabilityStudy(variant, collision=True, margin_m=margin_m)
    kin = ReachabilityStudy(variant, collision=False)
    kept: list[Goal] = []
    kinematic: list[Goal] = []
    n = 0
    try:
        while len(kept) < count and n < max_candidates:
            n += 1
            sid, p, zyx = sample_goal(rng, starts, box)
            r = free.study(p, zyx, seeds=seeds_per_goal, rng_seed=seed * 100_000 + n, stop_after_hits=1, miss_seeds=0)
            rk = r if r.found else kin.study(p, zyx, seeds=kinematic_seeds, rng_seed=seed * 100_000 + n, stop_after_hits=1, miss_seeds=0)
            p_world_m = (round(float(p[0]), 6), round(float(p[1]), 6), round(float(p[2]), 6))
            zyx_rad = (round(float(zyx[0]), 6), round(float(zyx[1]), 6), round(float(zyx[2]), 6))
            if r.found:
                kept.append(Goal(len(kept) + 1, sid, p_world_m, zyx_rad, contact_free=True, kinematic=True,
                                 reach=_reach_record(r)))
            if rk.found:
                kinematic.append(Goal(len(kinematic) + 1, sid, p_world_m, zyx_rad, contact_free=r.found, kinematic=True,
                                      reach=_reach_record(r if r.found else rk)))
            if progress:
                progress.write(f"candidate {n}: start {sid}, p {np.round(p, 3).tolist()}, zyx {np.round(zyx, 3).tolist()}: "
                               f"{'contact-free' if r.found else ('kinematic only' if rk.found else 'unreachable')} "
                               f"({len(kept)} kept)\n")
                progress.flush()
    finally:
        free.close()
        kin.close()
    info = {"seed": seed, "candidates": n, "orientation": "uniform on SO(3)",
            "box_m": {"lower": [float(v) for v in box[0]], "upper": [float(v) for v in box[1]]},
            "max_xy_from_start_m": MAX_XY_FROM_START_M,
            "study": {"seeds_per_goal": seeds_per_goal, "kinematic_seeds": kinematic_seeds, "stop_after_hits": 1,
                      "inflation_m": free.inflation_m, "margin_m": margin_m,
                      "singularity_threshold": free.threshold}}
    return (GoalSet(variant, kept, {**info, "kept": "contact-free reachable", "count": len(kept)}),
            GoalSet(variant, kinematic, {**info, "kept": "reachable without contact constraints", "count": len(kinematic)}))


def recheck(goal_set: GoalSet, margin_m: float | None = None, seeds: int = DEFAULT_SEEDS_PER_GOAL,
            rng_seed: int = 7, progress=None) -> list[tuple[Goal, bool, int]]:
    """The contact-free study again on every goal of a set (its variant; margin default the OCP's):
    [(goal, found, seeds tried)], seeds drawn afresh (``rng_seed``), stopping at the first hit."""
    from mmpc.tools.reachability import ReachabilityStudy

    margin_m = ocp_margin_m() if margin_m is None else float(margin_m)
    study = ReachabilityStudy(goal_set.variant, collision=True, margin_m=margin_m)
    out = []
    try:
        for g in goal_set.goals:
            r = study.study(g.p_world_m, g.zyx_rad, seeds=seeds, rng_seed=rng_seed * 100_000 + g.id,
                            stop_after_hits=1, miss_seeds=0)
            out.append((g, r.found, r.seeds))
            if progress:
                progress.write(f"goal {g.id}: {'contact-free reachable' if r.found else 'NOT found'} at margin "
                               f"{margin_m * 1e3:g} mm ({r.seeds} seeds)\n")
                progress.flush()
    finally:
        study.close()
    return out


_HEADER = """Random end-effector goals from the Table 1 starts, kept when {kept} ({count} of {n} candidates).
Generated by `python -m mmpc.tools.goals --seed {seed} --count {want}{variant_opt}{margin_opt}`: do not edit by hand.
Drawn: start uniform over Table 1's scenarios; position uniform in the OCP's backed-off box, within
{max_xy} m of the start's end effector in the plane; orientation uniform on SO(3). zyx_rad: R = Rz(a) Ry(b) Rx(c).
reach: the reachability study's pose (mmpc.tools.reachability; base pose [x, y, yaw], q, exact-shape clearance).
Run them through the whole stack: mmpc bench --goals {path}"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=1, help="seed of the set (default 1)")
    parser.add_argument("--count", type=int, default=60, help="contact-free goals to keep (default 60)")
    parser.add_argument("--variant", choices=VARIANTS, default="paper")
    parser.add_argument("--seeds-per-goal", type=int, default=DEFAULT_SEEDS_PER_GOAL,
                        help=f"IK starts a candidate at most (default {DEFAULT_SEEDS_PER_GOAL})")
    parser.add_argument("--out", type=Path, help="the contact-free set's file (default launch_configs/goals/random_<seed>.yaml)")
    parser.add_argument("--margin-m", type=float, help="the study's clearance beyond the spheres, m (default the OCP's "
                        "collision_self_margin_m)")
    parser.add_argument("--recheck", type=Path, metavar="FILE.yaml", help="write nothing: run the study again on this set's goals")


def run(args: argparse.Namespace) -> int:
    if args.count < 1 or args.seeds_per_goal < 1:
        raise ConfigError("--count and --seeds-per-goal: expected >= 1")
    if args.margin_m is not None and not (math.isfinite(args.margin_m) and args.margin_m >= 0):
        raise ConfigError(f"--margin-m {args.margin_m}: expected a number >= 0")
    if args.recheck:
        gs = GoalSet.load(args.recheck)
        res = recheck(gs, args.margin_m, args.seeds_per_goal, progress=sys.stderr)
        missed = [g.id for g, found, _ in res if not found]
        print(f"{args.recheck}: {len(res) - len(missed)} of {len(res)} goals contact-free reachable at margin "
              f"{(ocp_margin_m() if args.margin_m is None else args.margin_m) * 1e3:g} mm"
              + (f"; not found: {', '.join(map(str, missed))}" if missed else ""))
        return 0 if not missed else 1
    free, kin = generate(args.variant, args.count, args.seed, args.seeds_per_goal, margin_m=args.margin_m,
                         progress=sys.stderr)
    out = args.out or goal_file(args.seed, args.variant)
    out_kin = out.with_name(out.stem + "_kinematic.yaml")
    vopt = "" if args.variant == "paper" else f" --variant {args.variant}"
    for gs, path in ((free, out), (kin, out_kin)):
        gs.write(path, _HEADER.format(kept=gs.info["kept"], count=len(gs.goals), n=gs.info["candidates"],
                                      seed=args.seed, want=args.count, variant_opt=vopt,
                                      margin_opt="" if args.margin_m is None else f" --margin-m {args.margin_m:g}",
                                      max_xy=MAX_XY_FROM_START_M, path=path.relative_to(Path.cwd()) if path.is_absolute()
                                      and path.is_relative_to(Path.cwd()) else path))
        print(f"{path}: {len(gs.goals)} goals ({gs.info['kept']}) of {gs.info['candidates']} candidates")
    return 0 if len(free.goals) >= args.count else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mmpc.tools.goals", description=__doc__.splitlines()[0])
    add_arguments(parser)
    try:
        return run(parser.parse_args(argv))
    except ConfigError as exc:
        print(f"goals: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
