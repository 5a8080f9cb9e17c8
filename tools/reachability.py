"""``mmpc reach``: is an end-effector goal reachable, and without contact? (issues 13 and 18)

    mmpc reach                                   # Table 1's eight goals, both variants, a Markdown table
    mmpc reach --variant pedestal --only 3 --seeds 200
    mmpc reach --goal 0.5 0.2 0.8 0 pi/2 0       # one goal [x, y, z, a, b, c], R = Rz(a) Ry(b) Rx(c)
    mmpc reach --no-collision                    # the paper's reachability: joint limits and singularity only

The question, for a goal pose (p_world_ee, R_world_ee) and a robot variant: is there a
configuration, the base pose (x, y, yaw) free and q within the joint limits, whose tool frame
is at the goal (|e_p| < 1e-4 m, E^theta = 3 - tr(R R_r^T) < 1e-8, eq. 16), with no contact
and det(J J^T) at or above the OCP's singularity threshold (``NmpcConfig.singularity_threshold``,
2 eps: the stages' value, eq. 15e)?

The method: one inverse-kinematics NLP (``mmpc.model.ik.ContactFreeIk``, the one implementation the
planner's posture recovery uses too: CasADi SX kinematics, IPOPT) from many seeded random starts,

    min_{x, y, yaw, q}  |p_world_ee - p_r|^2 + (3 - tr(R_world_ee R_r^T))      (1 m^2 ~ 1 of E^theta)
    s.t.  q_lower <= q <= q_upper,   det(J J^T) >= threshold,
          d(sphere_i, body) >= rho_i + margin   for the pairs that can meet (CONSTRAINED_PAIRS),

where the spheres are the arm's covering spheres (``CollisionModel.spheres``: they contain the
links' cylinders, so the constraints are conservative), the bodies the chassis box, the wheels,
the WAM base box, the floor, the other arm spheres and the obstacles (``signed_distance_sx``;
the chassis' footprint circles against obstacles that reach below its top). A seed whose
optimum has zero error is a pose that reaches the goal; when no seed has one, the best optimum
is the closest miss (the least error achievable under the constraints). Every pose returned
is then VERIFIED with the exact model: the tool frame by ``RobotModel.fk_world_ee``
(pinocchio), det(J J^T) by ``RobotModel.manipulability`` and contact with the URDF's own
shapes by ``ContactChecker.standalone(variant).contacts(tol_m=0.0)`` (PyBullet, obstacles
added as bodies). A seed counts as a hit only when the verification passes.

``--inflation-m`` sets the spheres' inflation over the cylinders (default the OCP's, 15 mm: the
study then answers "can the OCP's collision model reach it"); a small one (2 mm) answers for
the exact shapes up to 2 mm. ``--no-collision`` drops the contact constraints (the paper's
reachability; the verification still reports the contacts of the pose found).
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np

from mmpc.errors import ConfigError
from mmpc.model.collision import INFLATION_M
from mmpc.model.ik import CONSTRAINED_PAIRS, ORI_TOL, POS_TOL_M, ContactFreeIk
from mmpc.model.obstacles import Obstacle
from mmpc.model.pose import orientation_error_metric, rot_zyx
from mmpc.model.variants import VARIANTS

__all__ = ["POS_TOL_M", "ORI_TOL", "CONSTRAINED_PAIRS", "ReachPose", "ReachResult", "ReachabilityStudy",
           "study_table1", "markdown_table", "parse_pose"]

DEFAULT_SEEDS = 60


def _singularity_threshold() -> float:
    from mmpc.nmpc.config import NmpcConfig

    return float(NmpcConfig().singularity_threshold)


# --------------------------------------------------------------------------- results
@dataclass
class ReachPose:
    """One configuration and what the exact model says of it."""

    base_pose: list[float]        # x_m, y_m, yaw_rad
    q: list[float]                # rad
    position_error_m: float       # exact FK against the goal
    orientation_error: float      # E^theta, eq. (16)
    manipulability: float         # det(J J^T)
    contacts: list[str]           # exact shapes, "a/b depth mm", deepest first
    min_clearance_m: float        # the smallest signed distance of a checked pair (exact shapes; the
                                  # wrist bodies among themselves, always within mm, not counted)
    closest_pair: str             # ... and that pair
    at_limits: list[int]          # joints (1-based) within 1e-3 rad of a limit
    ipopt_status: str = ""

    def reaches(self, threshold: float) -> bool:
        return (self.position_error_m < POS_TOL_M and self.orientation_error < ORI_TOL
                and self.manipulability >= threshold)

    def ok(self, threshold: float, collision: bool) -> bool:
        return self.reaches(threshold) and (not collision or not self.contacts)


@dataclass
class ReachResult:
    """The study's verdict on one goal."""

    variant: str
    p_world_m: list[float]
    zyx_rad: list[float]
    collision: bool               # contact constraints on (False: the paper's reachability)
    inflation_m: float
    seeds: int
    hits: int                     # seeds whose verified optimum reaches the goal (contact-free if collision)
    found: bool
    best: ReachPose | None        # a pose that reaches the goal: the hit of the largest clearance
    closest: ReachPose | None     # when none reaches it: the feasible optimum of the least error
    closest_at_orientation: ReachPose | None = None   # ... and the least position error at the goal's orientation
    obstacles: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ReachResult":
        d = {k: v for k, v in d.items() if k in cls.__dataclass_fields__}
        for k in ("best", "closest", "closest_at_orientation"):
            if d.get(k) is not None:
                d[k] = ReachPose(**d[k])
        return cls(**d)


# --------------------------------------------------------------------------- the NLP
class ReachabilityStudy:
    """The IK NLP of one variant (module doc), built once, solved from many seeds."""

    def __init__(self, variant: str = "paper", *, collision: bool = True, inflation_m: float = INFLATION_M,
                 obstacles: Sequence[Obstacle] = (), margin_m: float = 0.0, threshold: float | None = None):
        threshold = _singularity_threshold() if threshold is None else float(threshold)
        self.ik = ContactFreeIk(variant, threshold, collision=collision, inflation_m=inflation_m, obstacles=obstacles,
                                margin_m=margin_m)
        self.variant, self.collision, self.inflation_m = self.ik.variant, self.ik.collision, self.ik.inflation_m
        self.obstacles, self.threshold, self.robot = self.ik.obstacles, self.ik.threshold, self.ik.robot
        self._checker = None

    def solve_from(self, p_goal, R_goal, w0, orientation_held: bool = False) -> tuple[np.ndarray, str]:
        """IPOPT from ``w0`` (``ContactFreeIk.solve_from``)."""
        return self.ik.solve_from(p_goal, R_goal, w0, orientation_held)

    def seed(self, p_goal, rng: np.random.Generator) -> np.ndarray:
        """A random start (``ContactFreeIk.seed``)."""
        return self.ik.seed(p_goal, rng)

    # ------------------------------------------------------------------ the exact check
    @property
    def checker(self):
        if self._checker is None:
            from mmpc.plant.contacts import ContactChecker

            self._checker = ContactChecker.standalone(self.variant)
            for ob in self.obstacles:
                self._checker.add_obstacle_body(ob.name, _bullet_body(self._checker._bc, ob))
        return self._checker

    def verify(self, p_goal, R_goal, base_pose, q, status: str = "") -> ReachPose:
        """The pose judged by the exact model (module doc)."""
        base_pose, q = np.asarray(base_pose, float), np.asarray(q, float)
        p, R = self.robot.fk_world_ee(base_pose, q)
        chk = self.checker
        chk.set_configuration(q, base_pose=tuple(base_pose))
        contacts = chk.contacts(tol_m=0.0)
        near = {k: v for k, v in chk.distances(max_distance_m=1.0).items() if not _wrist_pair(k)}
        lo, hi = self.robot.q_lower, self.robot.q_upper
        return ReachPose(
            base_pose=[float(v) for v in base_pose], q=[float(v) for v in q],
            position_error_m=float(np.linalg.norm(p - np.asarray(p_goal))),
            orientation_error=float(orientation_error_metric(R, R_goal)),
            manipulability=float(self.robot.manipulability(q)),
            contacts=[str(c) for c in contacts],
            min_clearance_m=float(min((d for d, _ in near.values()), default=1.0)),
            closest_pair=min(near, key=lambda k: near[k][0]) if near else "",
            at_limits=[i + 1 for i in range(7) if min(q[i] - lo[i], hi[i] - q[i]) < 1e-3],
            ipopt_status=status)

    def close(self) -> None:
        if self._checker is not None:
            self._checker.close()
            self._checker = None

    # ------------------------------------------------------------------ the study
    def study(self, p_goal, zyx_rad, seeds: int = DEFAULT_SEEDS, rng_seed: int = 0,
              stop_after_hits: int | None = None, miss_seeds: int = 40) -> ReachResult:
        """Solve from ``seeds`` seeded random starts; verdict, best pose or closest miss (then the
        second IK from ``miss_seeds`` starts: the least position error at the goal's orientation;
        0 skips it)."""
        p_goal = np.asarray(p_goal, float)
        R_goal = rot_zyx(*zyx_rad)
        rng = np.random.default_rng(rng_seed)
        hits: list[ReachPose] = []
        feasible: list[tuple[float, ReachPose]] = []
        n = 0
        for n in range(1, seeds + 1):
            w, status = self.solve_from(p_goal, R_goal, self.seed(p_goal, rng))
            pose = self.verify(p_goal, R_goal, w[:3], w[3:], status)
            if pose.ok(self.threshold, self.collision):
                hits.append(pose)
                if stop_after_hits and len(hits) >= stop_after_hits:
                    break
            elif pose.manipulability >= self.threshold and (not self.collision or not pose.contacts):
                feasible.append((pose.position_error_m ** 2 + pose.orientation_error, pose))
        best = max(hits, key=lambda h: h.min_clearance_m) if hits else None
        closest = None if hits else (min(feasible, key=lambda t: t[0])[1] if feasible else None)
        at_orientation = None
        if not hits and miss_seeds:
            for _ in range(miss_seeds):
                w, status = self.solve_from(p_goal, R_goal, self.seed(p_goal, rng), orientation_held=True)
                pose = self.verify(p_goal, R_goal, w[:3], w[3:], status)
                if (pose.orientation_error < ORI_TOL and pose.manipulability >= self.threshold
                        and (not self.collision or not pose.contacts)
                        and (at_orientation is None or pose.position_error_m < at_orientation.position_error_m)):
                    at_orientation = pose
        return ReachResult(self.variant, [float(v) for v in p_goal], [float(v) for v in zyx_rad], self.collision,
                           self.inflation_m, n, len(hits), bool(hits), best, closest, at_orientation,
                           [o.name for o in self.obstacles])


_WRIST = {"wam_link4", "wam_link5", "wam_link6", "wam_link7"}


def _wrist_pair(key: str) -> bool:
    """The wrist bodies among themselves: always within millimetres, never overlapping (they
    are not counted in the clearance)."""
    a, _, b = key.partition("/")
    return a in _WRIST and b in _WRIST


def _bullet_body(bc, ob: Obstacle) -> int:
    """A static, collision-only PyBullet body of ``ob`` (for the exact check)."""
    if ob.kind == "box":
        shape = bc.createCollisionShape(bc.GEOM_BOX, halfExtents=[s / 2 for s in ob.size_m])
    elif ob.kind == "sphere":
        shape = bc.createCollisionShape(bc.GEOM_SPHERE, radius=ob.size_m[0])
    else:
        shape = bc.createCollisionShape(bc.GEOM_CYLINDER, radius=ob.size_m[0], height=ob.size_m[1])
    orn = bc.getQuaternionFromEuler([0.0, 0.0, ob.yaw_rad])
    return bc.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, basePosition=list(ob.center_world_m),
                              baseOrientation=orn)


# --------------------------------------------------------------------------- Table 1
def study_table1(variants: Sequence[str] = VARIANTS, only: Sequence[int] | None = None, *, seeds: int = DEFAULT_SEEDS,
                 rng_seed: int = 0, collision: bool = True, inflation_m: float = INFLATION_M,
                 obstacles: Sequence[Obstacle] = (), progress=None) -> list[tuple[int, ReachResult]]:
    """The study of Table 1's references, per variant: [(scenario id, result)]."""
    from mmpc.model.scenarios import load_scenarios

    out = []
    for variant in variants:
        study = ReachabilityStudy(variant, collision=collision, inflation_m=inflation_m, obstacles=obstacles)
        try:
            for sid, sc in load_scenarios(variant=variant).items():
                if only and sid not in only:
                    continue
                r = study.study(sc.p_ref, sc.reference_pose_zyx[3:], seeds=seeds, rng_seed=rng_seed + sid)
                out.append((sid, r))
                if progress:
                    progress.write(f"{variant} scenario {sid}: {_verdict(r)}\n")
                    progress.flush()
        finally:
            study.close()
    return out


def _fmt_pose(p: ReachPose) -> str:
    b = ", ".join(f"{v:.3f}" for v in p.base_pose)
    q = ", ".join(f"{v:.2f}" for v in p.q)
    lim = f"; q{','.join(map(str, p.at_limits))} at limit" if p.at_limits else ""
    return (f"base ({b}), q ({q}); det {p.manipulability:.1e}, clearance {1e3 * p.min_clearance_m:.0f} mm "
            f"({p.closest_pair}){lim}")


def _verdict(r: ReachResult) -> str:
    if r.found:
        assert r.best is not None  # found: best is its pose
        return f"reachable, {r.hits}/{r.seeds} seeds: {_fmt_pose(r.best)}"
    if r.closest is None:
        return f"NOT reachable, {r.seeds} seeds, no seed ended feasible"
    c, o = r.closest, r.closest_at_orientation
    held = f"; at the goal's orientation {1e3 * o.position_error_m:.1f} mm: {_fmt_pose(o)}" if o else ""
    return (f"NOT reachable, {r.seeds} seeds; closest {1e3 * c.position_error_m:.1f} mm / E^theta "
            f"{c.orientation_error:.2e}: {_fmt_pose(c)}{held}")


def markdown_table(rows: Sequence[tuple[int | str, ReachResult]], kinematic: dict | None = None) -> str:
    """One line a (goal, variant); ``kinematic``: {(id, variant): ReachResult without contact constraints}."""
    head = ["scenario", "variant", "contact-free reachable", "seeds found", "pose found / closest miss"]
    if kinematic is not None:
        head.insert(4, "without contact constraints")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for sid, r in rows:
        if r.found:
            assert r.best is not None  # found: best is its pose
            cell = _fmt_pose(r.best)
        elif r.closest is not None:   # the miss in numbers (the poses are in the JSON)
            c, o = r.closest, r.closest_at_orientation
            cell = f"closest miss {1e3 * c.position_error_m:.1f} mm / E^theta {c.orientation_error:.1e}"
            if o is not None:
                cell += f"; {1e3 * o.position_error_m:.1f} mm at the goal's orientation"
            notes = [f"q{', q'.join(map(str, c.at_limits))} at their limits"] if c.at_limits else []
            notes.append(f"{1e3 * c.min_clearance_m:.0f} mm from {c.closest_pair}")
            cell += f" ({'; '.join(notes)})"
        else:
            cell = "no feasible optimum"
        row = [str(sid), r.variant, "yes" if r.found else "**no**", f"{r.hits}/{r.seeds}"]
        if kinematic is not None:
            k = kinematic.get((sid, r.variant))
            row.append("n/a" if k is None else (f"yes ({k.hits}/{k.seeds}" + (
                f"; that pose touches: {k.best.contacts[0]}" if k.found and k.best.contacts else "") + ")"
                if k.found else "no"))
        lines.append("| " + " | ".join(row + [cell]) + " |")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- command line
def parse_pose(values: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """``x y z a b c`` (numbers or pi expressions) -> (p, zyx)."""
    from mmpc.model.scenarios import parse_number

    if len(values) != 6:
        raise ConfigError(f"--goal: expected 6 values x y z a b c, got {len(values)}")
    v = np.array([parse_number(s if not _is_float(s) else float(s), f"--goal[{i}]") for i, s in enumerate(values)])
    return v[:3], v[3:]


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--variant", choices=(*VARIANTS, "both"), default="both", help="robot variant (default both)")
    parser.add_argument("--only", metavar="IDS", help="Table 1 scenarios, e.g. 1,3 or 2-5 (default all)")
    parser.add_argument("--goal", nargs=6, metavar=("X", "Y", "Z", "A", "B", "C"), help="one goal instead of Table 1's")
    parser.add_argument("--seeds", type=int, default=DEFAULT_SEEDS, help=f"random IK starts a goal (default {DEFAULT_SEEDS})")
    parser.add_argument("--rng-seed", type=int, default=0, help="seed of the starts (default 0; Table 1: + scenario id)")
    parser.add_argument("--inflation-m", type=float, default=INFLATION_M,
                        help=f"covering spheres' inflation over the cylinders (default the OCP's {INFLATION_M:g} m)")
    parser.add_argument("--no-collision", action="store_true", help="no contact constraints (the paper's reachability)")
    parser.add_argument("--compare", action="store_true", help="also run without contact constraints, one more column")
    parser.add_argument("--obstacles", metavar="FILE.yaml", help="a YAML file with an `obstacles:` list (world frame)")
    parser.add_argument("--json", action="store_true", help="results as JSON on stdout")
    parser.add_argument("--out", metavar="DIR", help="also write reach.md and reach.json into DIR")
    parser.add_argument("--from-json", metavar="FILE", help="solve nothing: the table of an earlier run's reach.json")


def _load_obstacles(path: str | None) -> tuple[Obstacle, ...]:
    if not path:
        return ()
    from mmpc import config
    from mmpc.model.obstacles import parse_obstacles

    doc = config.load_yaml(path)
    return parse_obstacles(doc.get("obstacles") if isinstance(doc, dict) else doc, source=f"{path}: obstacles")


def run(args: argparse.Namespace) -> int:
    from mmpc.tools.scenarios import parse_only

    if args.seeds < 1 or not (args.inflation_m > 0):
        raise ConfigError("--seeds: expected >= 1; --inflation-m: expected > 0")
    if args.from_json:
        doc = json.loads(open(args.from_json).read())
        json_rows = [(d["goal"], ReachResult.from_dict(d)) for d in doc["rows"]]
        kin = {(d["goal"], d["variant"]): ReachResult.from_dict(d) for d in doc["without_contact_constraints"]}
        print(markdown_table(json_rows, kin or None), end="")
        return 0
    variants = VARIANTS if args.variant == "both" else (args.variant,)
    obstacles = _load_obstacles(args.obstacles)
    collision = not args.no_collision
    kw = dict(seeds=args.seeds, rng_seed=args.rng_seed, inflation_m=args.inflation_m, obstacles=obstacles)
    rows: Sequence[tuple[int | str, ReachResult]]
    kin_rows: Sequence[tuple[int | str, ReachResult]]
    if args.goal:
        p, zyx = parse_pose(args.goal)
        goal_rows: list[tuple[int | str, ReachResult]] = []
        goal_kin_rows: list[tuple[int | str, ReachResult]] = []
        rows, kin_rows = goal_rows, goal_kin_rows
        for v in variants:
            for coll, dest in ((collision, goal_rows), (False, goal_kin_rows)):
                if dest is goal_kin_rows and not (args.compare and collision):
                    continue
                s = ReachabilityStudy(v, collision=coll, inflation_m=args.inflation_m, obstacles=obstacles)
                try:
                    dest.append(("goal", s.study(p, zyx, seeds=args.seeds, rng_seed=args.rng_seed)))
                finally:
                    s.close()
    else:
        only = parse_only(args.only) if args.only else None
        rows = study_table1(variants, only, collision=collision, progress=sys.stderr, **kw)
        kin_rows = study_table1(variants, only, collision=False, progress=sys.stderr, **kw) if args.compare and collision else []
    kinematic = {(sid, r.variant): r for sid, r in kin_rows} if kin_rows else None
    doc = json.dumps({"rows": [{"goal": sid, **r.as_dict()} for sid, r in rows],
                      "without_contact_constraints": [{"goal": sid, **r.as_dict()} for sid, r in kin_rows]}, indent=2)
    table = markdown_table(rows, kinematic)
    if args.out:
        from pathlib import Path

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "reach.json").write_text(doc + "\n")
        (out / "reach.md").write_text(table)
    print(doc if args.json else table, end="\n" if args.json else "")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mmpc.tools.reachability", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
