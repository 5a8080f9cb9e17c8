"""The physics core of the plant: the mobile manipulator in PyBullet (no zenoh here).

How the robot is simulated (and where it departs from the real one):

- **Base**: the planar URDF twin (``world -> base_x_joint -> base_y_joint -> base_yaw_joint
  -> base_link``) is driven by three velocity motors. The planner's twist u is in
  ``base_link`` (eq. 1) while the prismatic joints are world x and y, so every physics step
  the translation is rotated by the yaw at the middle of the step,
  ``(xdot, ydot) = Rz(yaw + u3 dt/2) (u1, u2)``, which makes one step's displacement the
  chord of the exact arc (error O(dt^3)). The motors' force limit is the traction the
  mecanum wheels can transmit: ``|F| <= F_max = traction_coeff * m_total * g`` for the
  horizontal resultant (shared between the x and y motors along the velocity change) and
  ``F_max * sqrt(l^2 + w^2)`` about z (m_total from the URDF's inertials). Rollers are not
  simulated: a mecanum base on a flat floor moves as its wheel speeds say, up to traction.
- **Wheels**: the four continuous joints are velocity-driven at ``omega = H u`` (eq. 2) with
  the URDF's effort, so their encoders mean something. Nothing touches them: there is no
  ground collision (DIRECT mode loads no ground; the GUI's ground plane collides with
  nothing), so they never fight the planar motors. When the base cannot follow (force
  limit reached) the wheels still turn at H u: that is wheel slip, as on the real robot.
- **Arm**: the seven joints are velocity-driven with the URDF's effort (the WAM's torque
  limits), under gravity, so inertia and gravity make the real motion differ from the
  command. PyBullet also enforces the URDF's position limits as hard stops. A drive at its
  torque limit can be back-driven past its (in-U) target: reversing every joint at full
  speed in one period makes wam_j2 (60 N m) overshoot 0.5 rad/s by up to 20 % and wam_j4
  (20 N m) by up to 60 % for a few ms, through the mass matrix's coupling to the other
  joints' accelerations (pinocchio's ABA with the torques PyBullet reports gives the same
  speeds; halving the step or 10x the solver iterations changes nothing). The monitor counts
  that as drive tracking, not a violation of U (``mmpc.plant.monitor``).
- **Hardware limits, whatever the planner sent**: the twist is scaled as a whole so that
  ``||H u||_inf <= omega_max`` (the set U_mr after eq. 2), joint speeds are clipped to
  ``qdot_max`` (URDF ``velocity``), and a joint at a position limit is not driven further
  out (its speed towards the limit is cut to what reaches the limit in one step).
- **Zero-order hold and watchdog**: see ``CommandGate``.

Time is an integer number of physics steps; stamps are integer nanoseconds of simulation
time, ``t_ns = round(n dt 1e9)`` with dt an exact fraction (1/240 s stays exact at every
control instant).

**Contacts are measured, not simulated**: PyBullet's self-collision stays off (its default),
the floor and the obstacle bodies are collision-filtered out of the physics, so nothing ever
pushes the robot (a real arm would stop or break; this one passes through, and the tally
shows by how much). A ``ContactChecker`` (``mmpc.plant.contacts``) on the plant's own body
measures, every ``contact_check_every_steps`` physics steps (default 1: every step), the signed
distance of every pair the collision model checks (``mmpc.model.collision``: the SRDF's pairs
left out), of every link but the wheels to the floor, and of every link to every obstacle; a
pair overlapping deeper than ``contact_tol_m`` is a ``contact`` violation in the monitor.
"""
from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from mmpc.errors import ConfigError, MmpcError, ModelError
from mmpc.model.collision import collision_model
from mmpc.model.mecanum import scale_to_wheel_limit
from mmpc.model.obstacles import Obstacle
from mmpc.model.pose import rot_from_quat, rot_z
from mmpc.model.robot import BASE_FRAME, EE_FRAME, RobotModel
from mmpc.model.variants import urdf_path as variant_urdf_path
from mmpc.plant.bullet import BoundBullet
from mmpc.plant.command import Command, CommandGate
from mmpc.plant.contacts import ContactChecker
from mmpc.plant.monitor import ConstraintMonitor
from mmpc.plant.params import PlantParams
from mmpc.plant.sensors import (BaseFixSample, DelayLine, JointStateSample, PoseSample, Schedule,
                                fix_covariance)

__all__ = ["PlantSim", "InitialState", "Outputs"]

BASE_JOINTS = ("base_x_joint", "base_y_joint", "base_yaw_joint")
BASE_AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
#: a drive whose applied torque is this fraction of its limit counts as saturated
SATURATED = 0.999
#: obstacle colour in the GUI (RGBA)
OBSTACLE_RGBA = (0.85, 0.45, 0.1, 0.6)


@dataclass(frozen=True)
class InitialState:
    """Where the robot starts, at rest: base pose in ``world`` and arm configuration."""

    x_m: float
    y_m: float
    yaw_rad: float
    q_rad: tuple[float, ...]

    @classmethod
    def from_scenario(cls, number: int, variant: str = "paper") -> "InitialState":
        """The stored initial configuration of Table 1's scenario ``number`` (mmpc.model.scenarios)."""
        from mmpc.model.scenarios import resolve_start

        (x, y, yaw), q = resolve_start(None, None, None, number, variant)
        return cls(x, y, yaw, q)


@dataclass
class Outputs:
    """What one physics step produced for the wire (each field None/empty when not due)."""

    t_ns: int
    control_instant: bool = False
    joint_state: JointStateSample | None = None
    base_truth: PoseSample | None = None
    ee_truth: PoseSample | None = None
    base_fixes: list[BaseFixSample] = field(default_factory=list)


@dataclass
class _TrueState:
    """The joint states PyBullet reports, split by group (cached after every step)."""

    base_q: np.ndarray      # x_m, y_m, yaw_rad
    base_v: np.ndarray
    base_f: np.ndarray      # applied motor force / torque
    wheel_q: np.ndarray
    wheel_v: np.ndarray
    wheel_tau: np.ndarray
    arm_q: np.ndarray
    arm_v: np.ndarray
    arm_tau: np.ndarray


class PlantSim:
    """The simulated robot: ``submit`` commands, ``step`` physics, read ``Outputs``."""

    def __init__(self, params: PlantParams, initial: InitialState, model: RobotModel | None = None,
                 planar_urdf: Path | None = None) -> None:
        try:
            import pybullet
        except ImportError as exc:  # the simulator is the one heavy optional piece
            raise MmpcError("plant: pybullet is not installed; `pip install pybullet` (or `make setup`)") from exc

        if params.gui and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
            # PyBullet's GUI would end the process without an X server
            raise ConfigError("plant: gui=true needs a display, and DISPLAY is not set")
        self.params = params
        self.model = model if model is not None else RobotModel.load(params.variant)
        self._pb = pybullet
        self._bc = BoundBullet(pybullet.connect(pybullet.GUI if params.gui else pybullet.DIRECT))
        self._dt = params.physics_dt_frac_s
        self.dt_s = float(self._dt)
        self._lockstep = params.mode == "lockstep"
        self.n_steps = 0
        self._load(planar_urdf or variant_urdf_path(params.variant, planar=True))
        self._check_urdf_matches_facts()
        self._force_limits = self._motor_force_limits()

        n_arm = len(self.model.arm_joint_names)
        self.gate = CommandGate(n_joints=n_arm, watchdog_ns=params.watchdog_ns, max_age_ns=params.max_command_age_ns)
        self._held: tuple[np.ndarray, np.ndarray] = (np.zeros(3), np.zeros(n_arm))  # limited (u, qdot)
        self.clipped = {"twist_scaled": 0, "joint_speed_clipped": 0}
        self.limit_guard_steps = 0
        self.base_saturated_steps = 0
        self.pybullet_wall_s = 0.0  # wall time inside stepSimulation (the benchmark splits on it)

        self.monitor = ConstraintMonitor(
            q_lower_rad=self.model.q_lower, q_upper_rad=self.model.q_upper,
            qdot_max_rad_s=self.model.qdot_max_rad_s, omega_max_rad_s=self.model.omega_max_rad_s,
            ee_lower_m=None if params.ee_box_lower_m is None else np.asarray(params.ee_box_lower_m, float),
            ee_upper_m=None if params.ee_box_upper_m is None else np.asarray(params.ee_box_upper_m, float),
            joint_limit_tol_rad=params.joint_limit_tol_rad, speed_limit_tol=params.speed_limit_tol,
            contacts_checked=params.contact_check_every_steps > 0)
        # contacts: measured on this body, never a force (module doc)
        self.contacts = ContactChecker(self._bc, self.body, self._link_index, collision_model(params.variant))
        self._contact_every = params.contact_check_every_steps
        self.contact_wall_s = 0.0   # wall time in the contact checks (the benchmark reports it)
        self.obstacles: tuple[Obstacle, ...] = ()
        self._obstacle_bodies: dict[str, int] = {}
        self.set_obstacles(params.obstacle_set)

        rng_js, rng_fix = (np.random.default_rng(s) for s in np.random.SeedSequence(params.seed).spawn(2))
        self._rng_js, self._rng_fix = rng_js, rng_fix
        self._js_schedule = Schedule(round(1e9 / params.joint_state_rate_hz))
        self._fix_schedule = Schedule(round(1e9 / params.fix_rate_hz))
        self._fix_cov = fix_covariance(params.noise.fix_position_std_m, params.noise.fix_yaw_std_rad)
        self.reset(initial)

    # ------------------------------------------------------------------ set-up
    def _load(self, urdf_path: Path) -> None:
        bc = self._bc
        if not Path(urdf_path).is_file():
            raise ModelError(f"plant: URDF {urdf_path} not found; run `python -m mmpc.tools.urdf_gen`")
        bc.resetSimulation()
        bc.setTimeStep(self.dt_s)
        bc.setGravity(0.0, 0.0, -self.params.gravity_m_s2)
        # PyBullet's default solver residual (1e-7) lets a velocity motor holding zero speed
        # creep under gravity (3e-4 rad/s at wam_j6); 1e-12 brings it to ~3e-6 rad/s.
        bc.setPhysicsEngineParameter(solverResidualThreshold=1e-12)
        flags = bc.URDF_USE_INERTIA_FROM_FILE
        self.body = bc.loadURDF(str(urdf_path), useFixedBase=True, flags=flags)
        self._joint_index: dict[str, int] = {}
        self._link_index: dict[str, int] = {}
        self._joint_info: dict[str, tuple] = {}
        for j in range(bc.getNumJoints(self.body)):
            info = bc.getJointInfo(self.body, j)
            name = info[1].decode()
            self._joint_index[name] = j
            self._joint_info[name] = info
            self._link_index[info[12].decode()] = j
            bc.changeDynamics(self.body, j, linearDamping=0.0, angularDamping=0.0)
        missing = [n for n in (*BASE_JOINTS, *self.model.wheel_joint_names, *self.model.arm_joint_names)
                   if n not in self._joint_index]
        for link in (BASE_FRAME, EE_FRAME):
            if link not in self._link_index:
                missing.append(f"link {link}")
        if missing:
            raise ModelError(f"plant: URDF {urdf_path} lacks {missing}; expected the planar variant "
                             f"(world -> base_x_joint -> base_y_joint -> base_yaw_joint -> base_link)")
        self._joint_state_names = (*self.model.arm_joint_names, *self.model.wheel_joint_names)
        self._base_idx = [self._joint_index[n] for n in BASE_JOINTS]
        self._wheel_idx = [self._joint_index[n] for n in self.model.wheel_joint_names]
        self._arm_idx = [self._joint_index[n] for n in self.model.arm_joint_names]
        self._all_idx = self._base_idx + self._wheel_idx + self._arm_idx
        self._base_link = self._link_index[BASE_FRAME]
        self._ee_link = self._link_index[EE_FRAME]
        self.total_mass_kg = sum(bc.getDynamicsInfo(self.body, j)[0] for j in range(-1, bc.getNumJoints(self.body)))
        if self.params.gui:
            self._add_gui_ground()

    def _add_gui_ground(self) -> None:
        """A ground plane to look at; it collides with nothing (wheels must not touch it)."""
        import pybullet_data

        bc = self._bc
        bc.setAdditionalSearchPath(pybullet_data.getDataPath())
        plane = bc.loadURDF("plane.urdf")
        bc.setCollisionFilterGroupMask(plane, -1, 0, 0)
        bc.resetDebugVisualizerCamera(cameraDistance=3.5, cameraYaw=45.0, cameraPitch=-30.0,
                                      cameraTargetPosition=[0.0, 0.0, 0.6])

    def _check_urdf_matches_facts(self) -> None:
        """The planar joints must be x, y, z axes; the arm's limits must be the model's."""
        for name, axis in zip(BASE_JOINTS, BASE_AXES):
            got = tuple(float(a) for a in self._joint_info[name][13])
            if not np.allclose(got, axis):
                raise ModelError(f"plant: URDF joint {name} has axis {got}, expected {axis}")
        lo = np.array([self._joint_info[n][8] for n in self.model.arm_joint_names])
        hi = np.array([self._joint_info[n][9] for n in self.model.arm_joint_names])
        if not (np.allclose(lo, self.model.q_lower) and np.allclose(hi, self.model.q_upper)):
            raise ModelError("plant: the PyBullet-parsed arm limits differ from the robot model's")

    def _motor_force_limits(self) -> np.ndarray:
        """Max force/torque per driven joint: base from traction, wheels and arm from URDF effort.

        (The planar joints' own URDF effort is a placeholder of the generator, not a robot fact.)
        """
        f_base_n = self.params.traction_coeff * self.total_mass_kg * self.params.gravity_m_s2
        lever_m = math.hypot(self.model.half_wheelbase_m, self.model.half_track_m)
        base = [f_base_n, f_base_n, f_base_n * lever_m]
        wheels = [self._joint_info[n][10] for n in self.model.wheel_joint_names]
        arm = [self._joint_info[n][10] for n in self.model.arm_joint_names]
        limits = np.array(base + wheels + arm, dtype=float)
        if not np.all(limits > 0.0):
            raise ModelError("plant: every driven joint needs a URDF effort > 0")
        return limits

    def reset(self, initial: InitialState) -> None:
        """Put the robot at ``initial`` at rest; time restarts at 0, counters are kept."""
        q0 = np.asarray(initial.q_rad, dtype=float)
        if q0.shape != (len(self._arm_idx),):
            raise ConfigError(f"plant: initial q has {q0.size} entries, expected {len(self._arm_idx)}")
        bc = self._bc
        for j, v in zip(self._base_idx, (initial.x_m, initial.y_m, initial.yaw_rad)):
            bc.resetJointState(self.body, j, v, 0.0)
        for j in self._wheel_idx:
            bc.resetJointState(self.body, j, 0.0, 0.0)
        for j, v in zip(self._arm_idx, q0):
            bc.resetJointState(self.body, j, float(v), 0.0)
        self.n_steps = 0
        self._js_schedule.next_ns = self._fix_schedule.next_ns = 0
        self._fix_delay = DelayLine(round(self.params.fix_latency_s * 1e9))
        self.fixes_published = 0  # base-pose fixes out so far (a fix with latency leaves late)
        self._state = self._read_state()
        p, _ = self._link_frame(self._base_link)
        expected = (initial.x_m, initial.y_m, self.model.base_height_m)
        if not np.allclose(p, expected, atol=1e-6):
            raise ModelError(f"plant: base_link at {p.tolist()} after reset, expected {list(expected)}; the planar "
                             "joints' origins must put base_link at the model's base height above the world origin")

    # ------------------------------------------------------------------ obstacles
    def set_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        """Replace the obstacle bodies at once: static PyBullet bodies (box turned by its yaw,
        sphere, upright cylinder) with a visual shape for the GUI, filtered out of the physics
        (no force on the robot) and checked for contact with every link from the next step."""
        obstacles = tuple(obstacles)
        names = [o.name for o in obstacles]
        if len(set(names)) != len(names):
            raise ConfigError(f"plant: obstacle names must be unique, got {names}")
        bc = self._bc
        for name, body in self._obstacle_bodies.items():
            self.contacts.remove_obstacle_body(name)
            bc.removeBody(body)
        self._obstacle_bodies = {}
        for o in obstacles:
            body = self._obstacle_body(o)
            self._obstacle_bodies[o.name] = body
            self.contacts.add_obstacle_body(o.name, body)
        self.obstacles = obstacles

    def _obstacle_body(self, o: Obstacle) -> int:
        bc = self._bc
        if o.kind == "box":
            half = [s / 2 for s in o.size_m]
            col = bc.createCollisionShape(bc.GEOM_BOX, halfExtents=half)
            vis = bc.createVisualShape(bc.GEOM_BOX, halfExtents=half, rgbaColor=OBSTACLE_RGBA)
        elif o.kind == "sphere":
            col = bc.createCollisionShape(bc.GEOM_SPHERE, radius=o.size_m[0])
            vis = bc.createVisualShape(bc.GEOM_SPHERE, radius=o.size_m[0], rgbaColor=OBSTACLE_RGBA)
        elif o.kind == "cylinder":   # PyBullet's cylinder axis is the body's z: upright
            r, h = o.size_m
            col = bc.createCollisionShape(bc.GEOM_CYLINDER, radius=r, height=h)
            vis = bc.createVisualShape(bc.GEOM_CYLINDER, radius=r, length=h, rgbaColor=OBSTACLE_RGBA)
        else:
            raise ConfigError(f"plant: obstacle {o.name!r} has kind {o.kind!r}, expected box, sphere or cylinder")
        quat = bc.getQuaternionFromEuler((0.0, 0.0, o.yaw_rad))
        body = bc.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                                  basePosition=list(o.center_world_m), baseOrientation=quat)
        bc.setCollisionFilterGroupMask(body, -1, 0, 0)   # measured only: no contact force
        return body

    # ------------------------------------------------------------------ time
    @property
    def t_ns(self) -> int:
        """Simulation time of the current state, integer ns (exact integer arithmetic, half up)."""
        num, den = self._dt.numerator * 1_000_000_000, self._dt.denominator
        return (self.n_steps * num + den // 2) // den

    @property
    def at_control_instant(self) -> bool:
        return self.n_steps % self.params.steps_per_period == 0

    # ------------------------------------------------------------------ commands
    def submit(self, cmd: Command, awaited_state_ns: int | None = None) -> str | None:
        """Offer a command now; returns None if accepted, else the rejection reason."""
        reason = self.gate.submit(cmd, self.t_ns, awaited_state_ns)
        if reason is None:
            self._held = self._limit_command(cmd)
        return reason

    def _limit_command(self, cmd: Command) -> tuple[np.ndarray, np.ndarray]:
        """Hardware limits on a command: scale the twist to omega_max, clip qdot to qdot_max."""
        u = np.asarray(cmd.base_twist, dtype=float)
        u_lim = scale_to_wheel_limit(self.model.H, u, self.model.omega_max_rad_s)
        qdot = np.asarray(cmd.joint_velocities, dtype=float)
        qdot_lim = np.clip(qdot, -self.model.qdot_max_rad_s, self.model.qdot_max_rad_s)
        self.clipped["twist_scaled"] += int(not np.array_equal(u_lim, u))
        self.clipped["joint_speed_clipped"] += int(not np.array_equal(qdot_lim, qdot))
        return u_lim, qdot_lim

    def applied_command(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, qdot) the drives are following now (after limits; zeros under the watchdog)."""
        if self.gate.hold(self.t_ns) is None:
            return np.zeros(3), np.zeros(len(self._arm_idx))
        return self._held[0].copy(), self._held[1].copy()

    # ------------------------------------------------------------------ physics
    def step(self) -> Outputs:
        """One physics step under the held command; returns the samples that fell due."""
        u, qdot = self.applied_command()
        s = self._state
        # base: body twist -> world-frame planar joint speeds at the step's mid yaw (eq. 1)
        yaw_mid = s.base_q[2] + 0.5 * u[2] * self.dt_s
        v_world = rot_z(yaw_mid)[:2, :2] @ u[:2]
        # arm: do not drive a joint further out of its limits (cut to what reaches it in one step)
        lo = np.minimum((self.model.q_lower - s.arm_q) / self.dt_s, 0.0)
        hi = np.maximum((self.model.q_upper - s.arm_q) / self.dt_s, 0.0)
        qdot_safe = np.clip(qdot, lo, hi)
        self.limit_guard_steps += int(not np.array_equal(qdot_safe, qdot))
        omega = self.model.H @ u
        self.monitor.update_motor_targets(qdot_safe, omega)  # U at the motors (issue 10)
        targets = np.concatenate([v_world, u[2:3], omega, qdot_safe])
        forces = self._force_limits.copy()
        forces[:2] = self._traction_split(v_world - s.base_v[:2])
        self._bc.setJointMotorControlArray(self.body, self._all_idx, self._pb.VELOCITY_CONTROL,
                                           targetVelocities=targets.tolist(), forces=forces.tolist())
        t0 = time.perf_counter()
        self._bc.stepSimulation()
        self.pybullet_wall_s += time.perf_counter() - t0
        self.n_steps += 1
        self._state = s = self._read_state()
        self.base_saturated_steps += int(np.hypot(*s.base_f[:2]) >= SATURATED * self._force_limits[0]
                                         or abs(s.base_f[2]) >= SATURATED * self._force_limits[2])
        p_ee, quat_ee = self._link_frame(self._ee_link)
        n_base, n_wheel = len(self._base_idx), len(self._wheel_idx)
        wheel_lim, arm_lim = self._force_limits[n_base:n_base + n_wheel], self._force_limits[n_base + n_wheel:]
        self.monitor.update(s.arm_q, s.arm_v, s.wheel_v, p_ee,
                            arm_saturated=np.abs(s.arm_tau) >= SATURATED * arm_lim,
                            wheel_saturated=np.abs(s.wheel_tau) >= SATURATED * wheel_lim)
        if self._contact_every and self.n_steps % self._contact_every == 0:
            t0 = time.perf_counter()
            self.monitor.update_contacts(self.contacts.contacts(self.params.contact_tol_m))
            self.contact_wall_s += time.perf_counter() - t0
        return self._outputs(p_ee, quat_ee)

    def _traction_split(self, dv_world: np.ndarray) -> np.ndarray:
        """Force limits of the x and y motors: F_max shared along the needed velocity change.

        Traction bounds the resultant horizontal force (a circle, |F| <= F_max), not each
        world axis (a box would allow sqrt(2) F_max diagonally): each axis gets
        F_max |dv_i| / |dv|; with no change needed, F_max / sqrt(2) each.
        """
        f_max = self._force_limits[0]
        norm = float(np.hypot(*dv_world))
        if norm < 1e-9:
            return np.full(2, f_max / math.sqrt(2.0))
        return f_max * np.abs(dv_world) / norm

    def step_period(self) -> list[Outputs]:
        """Step to the next control instant; the last Outputs carries that instant's samples."""
        outs = [self.step()]
        while not self.at_control_instant:
            outs.append(self.step())
        return outs

    def _read_state(self) -> _TrueState:
        states = self._bc.getJointStates(self.body, self._all_idx)
        pos = np.array([st[0] for st in states])
        vel = np.array([st[1] for st in states])
        tau = np.array([st[3] for st in states])
        nb, nw = len(self._base_idx), len(self._wheel_idx)
        a, b = nb, nb + nw
        return _TrueState(pos[:a], vel[:a], tau[:a], pos[a:b], vel[a:b], tau[a:b], pos[b:], vel[b:], tau[b:])

    def _link_frame(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        """URDF frame of ``link`` in world (not its centre of mass): position (m), quaternion
        (x, y, z, w) with w >= 0."""
        ls = self._bc.getLinkState(self.body, link, computeForwardKinematics=True)
        quat = np.asarray(ls[5])
        return np.asarray(ls[4]), (-quat if quat[3] < 0.0 else quat)

    # ------------------------------------------------------------------ sensors
    def measure(self) -> Outputs:
        """Every sample now, regardless of schedule (the instant-0 measurements)."""
        return self._outputs(*self._link_frame(self._ee_link), force=True)

    def _outputs(self, p_ee: np.ndarray, quat_ee: np.ndarray, force: bool = False) -> Outputs:
        t = self.t_ns
        out = Outputs(t_ns=t, control_instant=self.at_control_instant)
        js_due = self._js_schedule.due(t)
        if js_due or out.control_instant or force:
            # lockstep: the joint state (what the planner answers) only at control instants
            if not self._lockstep or out.control_instant or force:
                out.joint_state = self._joint_state_sample(t)
            out.base_truth = PoseSample(t, *self._link_frame(self._base_link))
            out.ee_truth = PoseSample(t, p_ee, quat_ee)
            if self.params.manipulability_min is not None and not force:
                self.monitor.update_manipulability(self.model.manipulability(self._state.arm_q),
                                                   self.params.manipulability_min)
        if self._fix_schedule.due(t):
            self._fix_delay.push(self._fix_sample(t))
        out.base_fixes = self._fix_delay.pop_due(t)
        self.fixes_published += len(out.base_fixes)
        return out

    def _joint_state_sample(self, t_ns: int) -> JointStateSample:
        """Arm then wheels. Noise (SensorNoise): arm q, qdot additive; wheel speed relative + absolute.

        Wheel positions are the exact encoder angles; their speeds carry the noise the
        estimator's odometry is tuned for.
        """
        s, nz, rng = self._state, self.params.noise, self._rng_js
        n_arm, n_wh = s.arm_q.size, s.wheel_q.size
        arm_q = s.arm_q + nz.joint_position_std_rad * rng.standard_normal(n_arm)
        arm_v = s.arm_v + nz.joint_velocity_std_rad_s * rng.standard_normal(n_arm)
        wheel_v = (s.wheel_v * (1.0 + nz.wheel_speed_rel_std * rng.standard_normal(n_wh))
                   + nz.wheel_speed_abs_std_rad_s * rng.standard_normal(n_wh))
        return JointStateSample(
            stamp_ns=t_ns, names=self._joint_state_names,
            position=np.concatenate([arm_q, s.wheel_q]),
            velocity=np.concatenate([arm_v, wheel_v]),
            effort=np.concatenate([s.arm_tau, s.wheel_tau]))

    def _fix_sample(self, t_ns: int) -> BaseFixSample:
        """The localization fix: true x, y, yaw plus Gaussian noise (SensorNoise), yaw wrapped."""
        nz, rng = self.params.noise, self._rng_fix
        p_b, _ = self._link_frame(self._base_link)
        x, y, yaw = self._state.base_q
        e = rng.standard_normal(3)
        yaw_meas = yaw + nz.fix_yaw_std_rad * e[2]
        return BaseFixSample(
            stamp_ns=t_ns, x_m=float(x + nz.fix_position_std_m * e[0]),
            y_m=float(y + nz.fix_position_std_m * e[1]), z_m=float(p_b[2]),
            yaw_rad=float(math.atan2(math.sin(yaw_meas), math.cos(yaw_meas))),
            covariance=self._fix_cov.copy())

    # ------------------------------------------------------------------ ground truth
    @property
    def base_pose(self) -> np.ndarray:
        """True (x_m, y_m, yaw_rad) of base_link in world (yaw unwrapped)."""
        return self._state.base_q.copy()

    @property
    def base_velocity(self) -> np.ndarray:
        """True world-frame (xdot, ydot, yawdot)."""
        return self._state.base_v.copy()

    @property
    def arm_q(self) -> np.ndarray:
        return self._state.arm_q.copy()

    @property
    def arm_qdot(self) -> np.ndarray:
        return self._state.arm_v.copy()

    @property
    def wheel_omega(self) -> np.ndarray:
        return self._state.wheel_v.copy()

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """True (p_world_ee, R_world_ee)."""
        p, quat = self._link_frame(self._ee_link)
        return p, rot_from_quat(quat)

    # ------------------------------------------------------------------ diagnostics
    def status(self) -> dict[str, float | int | str | bool]:
        """Flat key/value pairs for the diagnostics topic."""
        g = self.gate
        out: dict[str, float | int | str | bool] = {
            "sim_time_s": round(self.t_ns * 1e-9, 6),
            "commands.accepted": g.accepted,
            "commands.fallback": g.fallbacks,
            "commands.rejected": g.rejected_total,
            "commands.none_yet": g.last_applied is None,
            "watchdog.active": g.watchdog_active,
            "watchdog.trips": g.watchdog_trips,
            "limits.twist_scaled": self.clipped["twist_scaled"],
            "limits.joint_speed_clipped": self.clipped["joint_speed_clipped"],
            "limits.position_guard_steps": self.limit_guard_steps,
            "base.force_saturated_steps": self.base_saturated_steps,
            "timing.pybullet_wall_s": round(self.pybullet_wall_s, 6),
            "timing.contact_check_wall_s": round(self.contact_wall_s, 6),
            "contacts.check_every_steps": self._contact_every,
            "contacts.obstacles": len(self.obstacles),
        }
        for reason, n in sorted(g.rejected.items()):
            out[f"commands.rejected.{reason}"] = n
        out.update(self.monitor.tracking_summary(self.dt_s))  # drive saturation: on "drives", not a violation
        out.update(self.monitor.summary(self.dt_s, {"manipulability": 1.0 / self.params.joint_state_rate_hz,
                                                    "contact": self._contact_every * self.dt_s}))
        return out

    def contact_status(self) -> dict[str, float]:
        """``"a/b"`` -> worst depth (mm) of every pair that has been in contact (diagnostics)."""
        return self.monitor.contact_summary()

    def close(self) -> None:
        if self._bc.connected:
            self._bc.disconnect()
            self._bc.connected = False

    def __enter__(self) -> "PlantSim":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
