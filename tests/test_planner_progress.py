"""ProgressSupervisor on synthetic error streams (no zenoh, no NMPC), and its wiring in PlannerCore.

Streams are one sample a control period (tau 0.15 s) with the planner's thresholds of the
shipped launch files (0.5 mm, E^theta 2.5e-6).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mmpc.errors import ConfigError
from mmpc.planner.core import HELD_STATUS, PlannerCore, StateSnapshot
from mmpc.planner.params import ConvergenceParams, PlannerParams
from mmpc.planner.progress import ProgressParams, ProgressSample, ProgressSupervisor

TAU_NS = 150_000_000
P_THR, E_THR = 0.5e-3, 2.5e-6
PARAMS = ProgressParams()  # stuck_after_s 15, recovery_s 15, one recovery


def sample(k: int, e_p: float, e_E: float = 1e-7, *, ok: bool = True, text: str = "converged",
           p=None, goal: int = 0, converged: bool = False) -> ProgressSample:
    """Period k: errors, the solve's outcome, the measured end-effector position (default: at rest)."""
    return ProgressSample(k * TAU_NS, e_p, e_E, ok, "" if ok else text,
                          np.zeros(3) if p is None else np.asarray(p, float), np.eye(3), goal, converged)


def feed(sup: ProgressSupervisor, samples) -> list[tuple[int, object]]:
    """[(period, event)] of every event the stream caused."""
    out = []
    for k, s in samples:
        out += [(k, e) for e in sup.update(s)]
    return out


def supervisor(**changes) -> ProgressSupervisor:
    return ProgressSupervisor(replace(PARAMS, **changes), P_THR, E_THR)


def periods(seconds: float) -> int:
    return round(seconds * 1e9 / TAU_NS)


def test_a_slow_but_steady_approach_is_never_stuck():
    # scenario 7's slowest stretch in the stack: 0.8 mm/s at 180 mm, the end effector within
    # 5 mm over 3 s (so "at rest" by the rest rule); then an exponential tail with a 40 s time constant
    sup = supervisor()
    n = periods(150)
    stream = []
    for k in range(n):
        t = k * TAU_NS * 1e-9
        e_p = 0.183 - 0.0008 * t if t < 30 else 0.159 * math.exp(-(t - 30) / 40)
        stream.append((k, sample(k, e_p, p=[0.0, 0.0, 0.0008 * t])))
    events = feed(sup, stream)
    # never stuck; the tail (40 s time constant) within 20 mm is slow: a recovery is tried, progress goes on
    assert [e.kind for _, e in events] == ["slow", "recovered"]
    (k_slow, slow), _ = events
    assert slow.reseed and slow.reason.startswith("closing too slowly") and slow.position_error_m < 0.02
    assert sup.phase == "progressing"
    assert feed(supervisor(slow_projection_s=None), stream) == []     # the slow rule off: nothing at all


def test_a_plateau_at_rest_is_stuck_after_stuck_after_s():
    sup = supervisor()
    # progress for 10 s (1 m -> 0.08 m), then at rest 80 mm short with noise far below the margins
    rng = np.random.default_rng(0)
    approach = [(k, sample(k, 1.0 - 0.092 * k * 0.15, p=[0.092 * k * 0.15, 0, 0])) for k in range(periods(10))]
    k0 = len(approach)
    p_rest = [0.92, 0, 0]
    plateau = [(k, sample(k, 0.08 + 1e-4 * rng.standard_normal(), p=p_rest)) for k in range(k0, k0 + periods(40))]
    events = feed(sup, approach + plateau)
    assert [e.kind for _, e in events] == ["stuck", "gave_up"]
    (k_stuck, stuck), (k_gave, gave) = events
    # the last progress: the plateau's first sample (94 mm -> 80 mm); stuck 15 s later to the period
    assert k_stuck - k0 == periods(15.0)
    assert stuck.reseed and stuck.reason.startswith("at rest 8") and "mm" in stuck.reason
    assert "from the goal" in stuck.reason
    # the recovery had its 15 s, then one gave_up with the closest errors reached
    assert (k_gave - k_stuck) * TAU_NS * 1e-9 == pytest.approx(15.0, abs=0.16)
    assert gave.closest_position_error_m <= 0.08 and gave.closest_position_error_m == pytest.approx(0.08, abs=5e-4)
    assert "made no progress" in gave.reason and sup.holding
    assert "closest_position_error_m=" in gave.detail() and "reason=" in gave.detail()


def test_every_solve_failing_is_stuck_with_the_statuses_counted():
    sup = supervisor()
    stream = [(k, sample(k, 0.25, ok=False, text="qp failed (hpipm status 1)" if k % 10 else "singular step"))
              for k in range(periods(16))]
    events = feed(sup, stream)
    assert len(events) == 1
    k, stuck = events[0]
    assert k * TAU_NS * 1e-9 == pytest.approx(15.0, abs=0.16)
    assert stuck.kind == "stuck" and stuck.reason.startswith("every solve failing for 15.0 s")
    assert "90 x 'qp failed (hpipm status 1)'" in stuck.reason and "11 x 'singular step'" in stuck.reason
    assert sup.phase == "recovering"


def test_moving_without_getting_closer_is_stuck_only_after_the_longer_limit():
    sup = supervisor()
    # the end effector circles at 0.1 m/s, 0.3 m from the goal, every solve fine
    stream = []
    for k in range(periods(50)):
        a = 0.1 * k * 0.15 / 0.3
        stream.append((k, sample(k, 0.3, 1e-3, p=[0.3 * math.cos(a), 0.3 * math.sin(a), 0.0])))
    events = feed(sup, stream)
    assert len(events) == 1
    k, stuck = events[0]
    assert k * TAU_NS * 1e-9 == pytest.approx(45.0, abs=0.16)
    assert stuck.reason.startswith("moving without getting closer")


def test_recovery_success_returns_to_normal_and_a_new_stall_uses_no_second_recovery():
    sup = supervisor()
    stall = [(k, sample(k, 0.05, ok=False, text="qp failed")) for k in range(periods(16))]
    events = feed(sup, stall)
    assert [e.kind for _, e in events] == ["stuck"]
    k0 = stall[-1][0] + 1
    # after the re-seed the solves succeed and the error falls: recovered
    moving = [(k, sample(k, 0.05 - 0.001 * (k - k0), p=[0.001 * (k - k0), 0, 0])) for k in range(k0, k0 + 20)]
    events = feed(sup, moving)
    assert [e.kind for _, e in events] == ["recovered"]
    assert sup.phase == "progressing" and not sup.holding
    # stuck again at rest: no recovery left (max_recoveries 1) -> stuck and gave_up at once, once
    k1 = moving[-1][0] + 1
    rest = [(k, sample(k, 0.031, p=[0.02, 0, 0])) for k in range(k1, k1 + periods(40))]
    events = feed(sup, rest)
    assert [e.kind for _, e in events] == ["stuck", "gave_up"]
    assert events[0][0] == events[1][0] and not events[0][1].reseed
    assert "no recovery left" in events[1][1].reason


def test_recovery_failure_gives_up_once_and_a_new_goal_starts_afresh():
    sup = supervisor()
    stream = [(k, sample(k, 0.12, ok=False, text="qp failed")) for k in range(periods(60))]
    events = feed(sup, stream)
    assert [e.kind for _, e in events] == ["stuck", "gave_up"]
    assert (events[1][0] - events[0][0]) * TAU_NS * 1e-9 == pytest.approx(15.0, abs=0.16)
    assert "every solve failing" in events[1][1].reason
    assert sup.holding
    # a new goal: supervised again from scratch
    k0 = stream[-1][0] + 1
    assert sup.update(sample(k0, 0.3, goal=1)) == [] and sup.phase == "progressing"


def test_converging_inside_the_thresholds_is_progress_and_convergence_ends_supervision():
    sup = supervisor()
    # inside both thresholds but the planner's hold not yet over: never stuck
    inside = [(k, sample(k, 0.4e-3, 1e-6)) for k in range(periods(30))]
    assert feed(sup, inside) == []
    k0 = inside[-1][0] + 1
    assert sup.update(sample(k0, 0.4e-3, 1e-6, converged=True)) == [] and sup.phase == "converged"
    # after convergence nothing more is said about that goal, whatever the errors do
    assert feed(sup, [(k, sample(k, 0.01, ok=False)) for k in range(k0 + 1, k0 + periods(40))]) == []


def test_disabled_supervision_says_nothing():
    sup = supervisor(enabled=False)
    assert feed(sup, [(k, sample(k, 0.1, ok=False)) for k in range(periods(60))]) == []
    assert sup.phase == "off" and not sup.holding


@pytest.mark.parametrize("key, value", [("stuck_after_s", 0.0), ("recovery_s", -1.0), ("min_improvement_rel", 0.0),
                                        ("failing_fraction", 1.5), ("max_recoveries", -1),
                                        ("stuck_moving_after_s", 5.0)])
def test_bad_params_are_refused(key, value):
    with pytest.raises(ConfigError, match=f"progress.{key}"):
        replace(PARAMS, **{key: value})


def test_at_rest_within_the_papers_thresholds_is_never_stuck():
    """0.6 mm from the goal on the planner's feedback: outside its own 0.5 mm, inside the paper's 1 mm
    (goal 16 of random_1.yaml was reported gave_up so): not stuck, however long."""
    sup = supervisor()
    assert feed(sup, [(k, sample(k, 0.6e-3, 1e-6)) for k in range(periods(60))]) == []
    assert sup.phase == "progressing"
    # 1.1 mm is outside the paper's: stuck, as before
    sup = supervisor()
    assert [e.kind for _, e in feed(sup, [(k, sample(k, 1.1e-3, 1e-6)) for k in range(periods(20))])] == ["stuck"]


def test_a_slow_approach_whose_recovery_fails_is_never_given_up():
    sup = supervisor()
    # within 20 mm, halving every 60 s: slow after the 30 s window
    tail = [(k, sample(k, 0.01 * 0.5 ** (k * TAU_NS * 1e-9 / 60), p=[1e-4 * k, 0, 0])) for k in range(periods(31))]
    events = feed(sup, tail)
    assert [e.kind for _, e in events] == ["slow"] and "halving every 60 s" in events[0][1].reason
    # the recovery: the error stands still for 15 s -> recovery_ended, back to progressing (no gave_up)
    k0 = tail[-1][0] + 1
    e_now = tail[-1][1].position_error_m
    events = feed(sup, [(k, sample(k, e_now, p=[1e-4 * k, 0, 0])) for k in range(k0, k0 + periods(15) + 1)])
    assert [e.kind for _, e in events] == ["recovery_ended"] and sup.phase == "progressing" and not sup.holding


def _drive(q_ik: np.ndarray, q_of_k, k0: int, n: int, e_p_of_k=lambda k: 0.05):
    """Samples k0..k0+n-1 of a posture drive: the joints ``q_of_k(k)``, moving (p changes)."""
    return [(k, replace(sample(k, e_p_of_k(k), p=[1e-3 * k, 0, 0]), q=q_of_k(k))) for k in range(k0, k0 + n)]


def test_the_posture_drive_ends_near_q_ik_then_the_pose_goal_recovers():
    sup = supervisor()
    stall = [(k, sample(k, 0.05)) for k in range(periods(16))]
    assert [e.kind for _, e in feed(sup, stall)] == ["stuck"]
    q_ik = np.full(7, 1.0)
    ev = sup.start_posture(q_ik, "found it")
    assert ev.kind == "recovery_posture" and "found it" in ev.reason and sup.phase == "posture"
    k0 = stall[-1][0] + 1
    # 20 periods from 0.5 rad away to q_ik; the error grows meanwhile (not stuck, not gave_up)
    drive = _drive(q_ik, lambda k: q_ik - max(0.0, 0.5 - 0.025 * (k - k0)), k0, 21, lambda k: 0.05 + 0.001 * (k - k0))
    events = feed(sup, drive)
    assert [e.kind for _, e in events] == ["posture_done"]
    k_done, done = events[0]
    assert done.posture_off and "reached q_ik" in done.reason and sup.phase == "recovering"
    assert sup.posture_q is None
    # then the pose goal alone closes in: recovered (against the bests at the stuck event)
    k1 = k_done + 1
    events = feed(sup, [(k, sample(k, 0.07 - 0.005 * (k - k1), p=[1e-3 * k, 0, 0])) for k in range(k1, k1 + 10)])
    assert [e.kind for _, e in events] == ["recovered"] and "posture drive" in events[0][1].reason


def test_a_posture_drive_that_does_not_arrive_ends_on_time_and_then_gives_up_without_progress():
    sup = supervisor(posture_drive_s=6.0)
    stall = [(k, sample(k, 0.05)) for k in range(periods(16))]
    feed(sup, stall)
    q_ik = np.zeros(7)
    sup.start_posture(q_ik, "found it")
    k0 = stall[-1][0] + 1
    events = feed(sup, _drive(q_ik, lambda k: np.full(7, 0.3), k0, periods(6) + 1))
    assert [e.kind for _, e in events] == ["posture_done"]
    k_done, done = events[0]
    # the drive started at the stuck period's stamp (k0 - 1)
    assert (k_done - (k0 - 1)) == periods(6) and "not reached" in done.reason and "0.300 rad" in done.reason
    rest = [(k, sample(k, 0.05)) for k in range(k_done + 1, k_done + 1 + periods(16))]
    events = feed(sup, rest)
    assert [e.kind for _, e in events] == ["gave_up"] and "posture drive" in events[0][1].reason
    assert (events[0][0] - k_done) == periods(15)


def test_no_posture_found_falls_back_to_the_cold_reseed():
    sup = supervisor()
    stall = [(k, sample(k, 0.05)) for k in range(periods(16))]
    feed(sup, stall)
    ev = sup.no_posture("0 of 6 IK starts reach the goal")
    assert ev.kind == "recovery_posture" and ev.reseed and "re-seeded cold" in ev.reason
    assert sup.phase == "recovering"
    k0 = stall[-1][0] + 1
    events = feed(sup, [(k, sample(k, 0.05)) for k in range(k0, k0 + periods(16))])
    assert [e.kind for _, e in events] == ["gave_up"] and "re-seeded cold" in events[0][1].reason


@pytest.mark.parametrize("key, value", [("recovery", "pray"), ("posture_seeds", -1), ("posture_weight", 0.0),
                                        ("posture_pose_scale", -0.1), ("posture_near_rad", 0.0),
                                        ("posture_drive_s", 0.0), ("posture_max_iter", 0)])
def test_bad_posture_params_are_refused(key, value):
    with pytest.raises(ConfigError, match=f"progress.{key}"):
        replace(PARAMS, **{key: value})


# --------------------------------------------------------------------------- in PlannerCore
class FailingNmpc:
    """Every solve fails (the zero fallback); counts solves and resets."""

    def __init__(self) -> None:
        self.solves = 0
        self.resets = 0

    def solve(self, measured, reference):
        from mmpc.planner.core import NmpcResult  # the real result type

        self.solves += 1
        p = np.asarray(measured.p_world_ee, float)
        return NmpcResult(u=np.zeros(3), qdot=np.zeros(7), fallback="zero", status=3, status_text="qp failed",
                          iterations=1, solve_time_s=0.001, solve_cpu_time_s=0.001, cost=math.nan, backend="stand-in",
                          predicted_p_world_ee=np.tile(p, (6, 1)),
                          predicted_theta=np.tile(np.eye(3).reshape(-1), (6, 1)), planned_controls=np.zeros((5, 10)))

    def reset(self) -> None:
        self.resets += 1


def test_core_reseeds_on_stuck_then_holds_at_rest_without_solving_until_a_new_goal():
    params = replace(PlannerParams(), convergence=ConvergenceParams(position_threshold_m=P_THR,
                                                                    orientation_threshold=E_THR))
    nmpc = FailingNmpc()
    core = PlannerCore(params, controller=nmpc)
    state = lambda k: StateSnapshot.from_pose(k * TAU_NS, (0.0, 0.0, 0.0), np.zeros(7),  # noqa: E731
                                              core.goal.p_world_ee + [0.0, 0.0, 0.1], core.goal.R_world_ee)
    kinds = []
    for k in range(periods(40)):
        step = core.step(state(k), k * TAU_NS)
        kinds += [(k, e.kind) for e in step.progress_events]
    assert [kind for _, kind in kinds] == ["stuck", "gave_up"]
    k_gave = kinds[1][0]
    assert nmpc.resets == 1 and core.reseeds == 1
    assert nmpc.solves == k_gave + 1  # no solve once it gave up
    assert step.held and step.status == HELD_STATUS and step.fallback == "zero"
    assert np.all(step.u == 0) and np.all(step.qdot == 0)
    assert core.counters()["held_at_rest"] == periods(40) - k_gave - 1
    # a new goal: solving again
    assert core.set_reference(core.goal.p_world_ee + [0.1, 0, 0], R_world_ee=core.goal.R_world_ee).accepted
    k = periods(40)
    step = core.step(state(k), k * TAU_NS)
    assert not step.held and nmpc.solves == k_gave + 2


# --------------------------------------------------------------------------- the replay tool on a log
def _write_log(path, errors, failing):
    """A log with the planner's solver_stats and the estimator's robot_state, one a period."""
    from mmpc.logger.recorder import McapRecorder, RunInfo
    from mmpc.msgs import codec, topics

    with McapRecorder(path, RunInfo(robot="mm0", seed=1, urdf_path="", urdf_text="")) as rec:
        log_ns = 1_000
        for k, (e_p, bad) in enumerate(zip(errors, failing)):
            stamp = 1_000_000_000 + k * TAU_NS
            for name, msg in (
                    ("robot_state", codec.new("mmpc_msgs/msg/RobotState", header=codec.header(stamp, "odom"),
                                              p_world_ee=[0.0, 0.0, 0.5], theta_world_ee=list(np.eye(3).reshape(-1)))),
                    ("solver_stats", codec.new("mmpc_msgs/msg/SolverStats", header=codec.header(stamp),
                                               state_stamp=codec.ns_to_time(stamp), position_error_m=e_p,
                                               orientation_error=1e-7, fallback=2 if bad else 0,
                                               status=3 if bad else 0, status_text="qp failed" if bad else ""))):
                log_ns += 1_000
                att = codec.Attachment(k + 1, log_ns, bytes([len(name)]) * 16).to_bytes()
                rec.record(topics.key(name, "mm0"), codec.encoding_for(topics.topic(name).type), att,
                           codec.encode(msg), log_ns)


def test_the_replay_tool_gives_the_events_the_planner_would_have_given(tmp_path):
    from mmpc.paths import LAUNCH_DIR
    from mmpc.tools.progress_replay import planner_settings, replay

    progress, convergence = planner_settings(LAUNCH_DIR / "default.yaml")
    assert convergence.position_threshold_m == P_THR and progress == ProgressParams()
    n = periods(40)
    _write_log(tmp_path / "failing.mcap", [0.25] * n, [True] * n)
    _write_log(tmp_path / "slow.mcap", [0.25 * math.exp(-k * 0.15 / 60) for k in range(n)], [False] * n)
    failing = replay(tmp_path / "failing.mcap", progress, convergence)
    assert [e.split(" ", 1)[0] for e in failing["events"]] == ["stuck", "gave_up"]
    assert "every solve failing for 15.0 s: 101 x 'qp failed'" in failing["events"][0]
    assert failing["longest_without_progress_s"] >= 15.0  # (counted from the stuck event on)
    slow = replay(tmp_path / "slow.mcap", progress, convergence)
    assert slow["events"] == [] and slow["longest_without_progress_s"] < 4.0
