"""MuJoCo backend: contact physics, DC motors and the wheel-speed loop.

One control step (``control_dt``) holds the command. The motors are MuJoCo ``dcmotor``
actuators (quasi-static DC motor, τ = (K/R)(u − K ω), seed 001 (3.6)) integrated with
``implicitfast`` so their back-EMF damping is implicit. The wheel-speed PI of seed 001
(3.10) runs in one of two places (``Conditions.speed_loop``):

- ``"physics"`` (default): inside the actuator, every physics step, so that a control step
  is ONE ``mujoco.mj_step(model, data, physics_steps_per_control)`` call with no Python
  between the physics steps. The dcmotor's on-board controller (inputs "pos vel voltage")
  commands τ = kp_t (θ_ref − θ) + kd_t (ω_ref − ω) [N·m] and drives the voltage
  v = (R/K) τ + K ω [V], clamped at the battery (its Vmax). The position setpoint θ_ref
  [rad] is the slew-limited activation of the "pos" input: `begin_step` sets the input to
  where the ramp must end, θ_ref(t0) + ω_ref·control_dt, and the slew limit to |ω_ref|, so
  θ_ref ramps at exactly ω_ref through the control step inside MuJoCo (ctrl held constant).
  θ_ref − θ is then the integral of the wheel-speed error, and with the gains of
  `formation_mj.physics.robots.SpeedLoopGains.physics_gains` the voltage law is seed 001
  (3.10) with its back-EMF feed-forward, in continuous time. Anti-windup: at the start of
  each control step the lead θ_ref − θ is cut back (never through zero) to where the
  demanded voltage sits at the clamp — the integral cannot wind up by more than
  ω_ref·control_dt inside one step.
- ``"discrete"``: seed 001 sec. 3.2.4 in Python every ``1/Conditions.speed_loop_rate``
  seconds: it measures the wheel speeds, computes the motor voltages with the PID (3.10)
  (discretized, zero-order hold) plus a back-EMF feed-forward, clamps them at the battery
  voltage, and holds them for the physics steps until its next update (`WheelSpeedLoop`;
  the actuators take the voltage directly).

``voltage`` commands drive the terminal voltage in both: in the physics loop through the
actuator's raw "voltage" input, with the controller's gains switched to kp_t = 0,
kd_t = K²/R and ω_ref = 0 — its drive voltage (R/K)(−K²/R ω) + K ω is then exactly 0 and
the motor sees the commanded voltage alone (MuJoCo compensates back-EMF in the controller
path only).

For batching, a control step is `begin_step` (validation, ctrl and model parameters
written) + the physics + `end_step` (divergence and plausibility checks); `step` does all
three when `single_call` is true.

State is read from ``qpos``/``qvel`` (always current after a step); the payload contact
forces come from ``contact`` sensors of the last physics step. (The robot files carry no
frame sensors: MuJoCo evaluates sensors at the start of a step, so after ``mj_step`` they
lag ``qpos`` by one physics step; see assets/README.md.)

After every control step `formation_mj.physics.monitor.StateMonitor` checks that the state
is physically plausible (speeds within what the motors allow, robots on the floor and above
it, the payload not thrown); `SimulationDiverged` names what it found, like MuJoCo's own
warnings.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from formation_mj.errors import ConfigError, SimulationDiverged
from formation_mj.maths import clip, whole_multiple, yaw_from_quat
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.monitor import StateMonitor, check_in_arena
from formation_mj.physics.raycast import MAX_RANGE
from formation_mj.physics.scene import OBSTACLE_RAY_GROUPS, RANGE_SITES, build_scene, robot_prefix
from formation_mj.physics.simulator import COMMAND_MODES, CommandMode, Simulator
from formation_mj.physics.world import Collisions, Obstacle, PayloadSpec, RobotPlacement

# Below this speed [m/s] both wheel and ground speed count as standing still (slip = 0).
SLIP_SPEED_FLOOR = 1e-3
WARNING_NAMES = [name for name in mujoco.mjtWarning.__members__ if name != "mjNWARNING"]
# Angular spacing [rad] of the ray fan of `MujocoSimulator.nearest_obstacle`: 0.5°. The fan
# finds the nearest point of the sampled bearings: on a flat face at distance d that is at
# most d(1/cos(δ/2) − 1) ≈ 1e-5·d too far, near a corner at most about d·δ ≈ 0.009·d, and
# the bearing is off by at most δ (tests/test_camera.py measures it against the exact
# kinematic query). A 90° field of view is 181 rays.
FAN_SPACING = math.radians(0.5)
# The site whose height a robot's camera rays start from (the range sensors' height).
CAMERA_SITE = "range_front"


class WheelSpeedLoop:
    """Discrete PID on the wheel speeds of all robots at once, seed 001 (3.10).

    u = K·ω_ref + K_P e + K_I Σe·T + K_D d,  e = ω_ref − ω  [rad/s],  clamped at ±u_max [V].
    d is the filtered derivative N s/(s + N) of e, discretized with backward Euler. The
    integrator does not integrate while the output is clamped (conditional anti-windup), so
    a saturated motor does not wind up.
    """

    def __init__(self, kp, ki, kd, n_filter, k_emf, u_max, period):
        self.kp, self.ki, self.kd = (np.asarray(x, dtype=float) for x in (kp, ki, kd))
        self.n_filter, self.k_emf, self.u_max = (np.asarray(x, dtype=float) for x in (n_filter, k_emf, u_max))
        self.period = float(period)
        self.use_derivative = bool(np.any(self.kd != 0.0))
        self._u_min = -self.u_max
        self._ki_period = self.ki * self.period
        shape = self.k_emf.shape
        self.integral_term = np.zeros(shape)
        self.derivative = np.zeros(shape)
        self.previous_error = np.zeros(shape)

    def set_voltage_limit(self, u_max: np.ndarray) -> None:
        self.u_max = np.asarray(u_max, dtype=float)
        self._u_min = -self.u_max

    def reset(self) -> None:
        self.integral_term[:] = 0.0
        self.derivative[:] = 0.0
        self.previous_error[:] = 0.0

    def update(self, reference: np.ndarray, feedforward: np.ndarray, measured: np.ndarray,
               saturated: np.ndarray) -> np.ndarray:
        """Voltages for this period; ORs the motors that hit the clamp into ``saturated``.
        ``feedforward`` is K·ω_ref, computed once per control step by the caller. This runs
        once per speed-loop period inside the physics loop, so it is kept to a few ufuncs:
        the integral is kept as the integral term K_I·Σe·T itself."""
        error = reference - measured
        raw = self.kp * error
        raw += feedforward
        raw += self.integral_term
        if self.use_derivative:
            alpha = self.n_filter * self.period
            self.derivative = ((self.derivative + self.n_filter * (error - self.previous_error))
                               / (1.0 + alpha))
            self.previous_error = error
            raw += self.kd * self.derivative
        voltage = np.minimum(raw, self.u_max)
        np.maximum(voltage, self._u_min, out=voltage)
        clamped = voltage != raw
        saturated |= clamped
        np.copyto(error, 0.0, where=clamped)
        error *= self._ki_period
        self.integral_term += error
        return voltage


# Slew limit [rad/s] written for a zero wheel-speed command: MuJoCo reads 0 as "unlimited",
# and a setpoint that is already where it should be must stay there.
_HOLD_SLEW = 1e-12
# The slew limit is |ω_ref| times this, so that rounding cannot leave the ramp a hair short
# of its end point after physics_steps_per_control steps (the last step lands exactly).
_SLEW_MARGIN = 1.0 + 1e-9


def ramp_start(reference, theta, omega, setpoint, dt, kp_t, kd_t, motor_k, r_over_k, k_over_r, battery):
    """Anti-windup of the physics loop for wheels ``[..., N, 2]`` (one world or a batch):
    where the controller would demand a voltage beyond the battery, the position setpoint
    is pulled back so that the demand sits at the clamp ±V (never through zero lead).

    ``reference`` ω_ref and ``omega`` ω [rad/s], ``theta`` θ and ``setpoint`` θ_ref [rad],
    ``dt`` the physics step [s]; ``kp_t`` [N·m/rad] and ``kd_t`` [N·m·s/rad] the controller's
    gains on θ_ref − θ and ω_ref − ω; K ``motor_k`` [V·s/rad], ``r_over_k`` R/K, ``k_over_r``
    K/R, ``battery`` V [V]. MuJoCo evaluates the force with the activation a step ahead
    (actearly), so the first physics step sees θ_ref + ω_ref·dt. The demanded torque is
    τ = kp_t (θ_ref − θ) + kd_t (ω_ref − ω) and the drive voltage (R/K) τ + K ω.

    Returns the setpoint to start the ramp from (rewritten for every wheel of a world where
    any wheel is beyond the clamp), whether each world was rewritten (``[...]``) and which
    wheels were beyond (``[..., N, 2]``)."""
    advance = reference * dt
    lead = setpoint - theta
    lead += advance
    p_term = reference - omega
    p_term *= kd_t
    demand = kp_t * lead
    demand += p_term  # τ the controller asks for [N·m]
    back_emf = motor_k * omega
    drive = r_over_k * demand
    drive += back_emf  # the voltage it would drive, unclamped [V]
    beyond = np.abs(drive) > battery
    clamped = np.logical_or.reduce(beyond, axis=(-2, -1))  # beyond.any(axis=(-2, -1))
    if clamped.any():
        # the lead that puts the demand at the clamp ±V, τ = (K/R)(±V − K ω)
        tau_high = k_over_r * (battery - back_emf)
        tau_low = k_over_r * (-battery - back_emf)
        high = np.maximum((tau_high - p_term) / kp_t, 0.0)
        low = np.minimum((tau_low - p_term) / kp_t, 0.0)
        rewritten = theta + clip(lead, low, high) - advance
        setpoint = np.where(clamped[..., None, None], rewritten, setpoint)
    return setpoint, clamped, beyond


def ramp_end(reference, start, control_dt):
    """Where the position setpoint's ramp ends after ``control_dt`` [s], θ_ref + ω_ref·τ
    [rad], and its slew limit |ω_ref| (with a margin, and a floor for ω_ref = 0) [rad/s],
    for wheels ``[..., N, 2]``."""
    slew = np.abs(reference)
    slew *= _SLEW_MARGIN
    slew += _HOLD_SLEW
    return start + reference * control_dt, slew


def controller_voltages(reference, theta, omega, setpoint, dt, kp_t, kd_t, motor_k, r_over_k, k_over_r,
                        battery):
    """The terminal voltage [V] the physics loop's controller drives, for wheels ``[..., N, 2]``
    (one world or a batch), and whether it sits at or beyond the clamp: v = (R/K)(kp_t
    (θ_ref + ω_ref·dt − θ) + kd_t (ω_ref − ω)) + K ω, clamped at ±V, with the setpoint one
    physics step ``dt`` ahead as MuJoCo applies it (actearly) and the command held on.
    Arguments as `ramp_start`'s (``k_over_r`` unused: the gains go in ``ramp_gains`` order)."""
    lead = setpoint - theta
    lead += reference * dt
    tau = kp_t * lead
    tau += kd_t * (reference - omega)
    raw = r_over_k * tau
    raw += motor_k * omega
    return clip(raw, -battery, battery), np.abs(raw) >= battery


NO_COLLISIONS = Collisions((), ())
# A contact between robots i and j needs their body discs to overlap once tilt is allowed
# for: a robot tilted by φ reaches up to top_plate_height·sin φ further out.
TOUCH_MARGIN = 1e-3  # [m]


def _rebuilt(cls: type, values: dict[str, Any]) -> Any:
    """``cls(**values)``: how `ReadOnlyArrays` records come back from pickle and deepcopy."""
    return cls(**values)


class ReadOnlyArrays:
    """A frozen dataclass record whose array fields are read-only, also in its copies: pickle
    and ``copy.deepcopy`` rebuild it through ``__init__`` (`_rebuilt`), so that its
    ``__post_init__`` marks the copies' arrays read-only too (unpickling would otherwise
    restore them writeable)."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):  # type: ignore[arg-type]  # a dataclass's mixin
            value = getattr(self, field.name)
            if isinstance(value, np.ndarray):
                value.setflags(write=False)

    def __reduce__(self):
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return _rebuilt, (type(self), values)


@dataclasses.dataclass(frozen=True, eq=False)
class ModelIndex(ReadOnlyArrays):
    """Where robot i's state and inputs live in the MjModel/MjData arrays of a compiled
    scene: index arrays over the robots in order, wheels ``[..., 2]`` left then right. Built
    once per model by `MujocoSimulator` (``sim.index``); every copy of the same robots,
    payload and obstacles has equal indices, so a batch stepper may use one copy's index
    for all. The arrays are read-only; use them to index ``data.qpos`` etc., e.g.
    ``data.qpos[index.pos[:, :2]]`` are the robots' (x, y) [m].

    Attributes:
        qpos_adr, dof_adr: [N] each robot's free joint: its first qpos / qvel address.
        pos: [N, 3] qpos of the body origin (x, y, z) [m], world frame.
        quat: [N, 4] qpos of the orientation quaternion (w, x, y, z).
        linvel: [N, 3] qvel of the linear velocity [m/s], world frame.
        yawrate: [N] qvel of the yaw rate [rad/s] (the free joint's angular velocity is in the
            body frame: its z component).
        wheel_qpos, wheel_dof: [N, 2] qpos (angle θ [rad]) / qvel (speed ω [rad/s]) of each
            wheel joint.
        actuator: [N, 2] actuator id of each wheel's motor (rows of ``model.actuator_*``,
            ``data.actuator_force``).
        ctrl: [N, 2] ctrl address of each motor's first input: the voltage (discrete loop)
            or the position setpoint (physics loop).
        ctrl_speed, ctrl_voltage: [N, 2] physics loop: ctrl of the speed setpoint ω_ref and
            of the raw voltage input (``ctrl + 1``, ``ctrl + 2``).
        slew_act: [N, 2] act address of each motor's slewed position setpoint θ_ref (physics
            loop).
        slew_prm: [2N] each motor's slew limit (``actuator_dynprm[actuator, 7]``) as an index
            into ``model.actuator_dynprm.reshape(-1)``, wheels in ``actuator.ravel()`` order.
        payload_qpos, payload_dof: the payload's free joint (first qpos / qvel address; its
            pose is ``qpos[payload_qpos:payload_qpos + 7]``), or None without a payload.
    """

    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    linvel: np.ndarray
    yawrate: np.ndarray
    wheel_qpos: np.ndarray
    wheel_dof: np.ndarray
    actuator: np.ndarray
    ctrl: np.ndarray
    ctrl_speed: np.ndarray
    ctrl_voltage: np.ndarray
    slew_act: np.ndarray
    slew_prm: np.ndarray
    payload_qpos: int | None
    payload_dof: int | None

    @classmethod
    def of(cls, model: mujoco.MjModel, n_robots: int) -> ModelIndex:
        """The index of ``model``, a scene of `formation_mj.physics.scene.build_scene` with
        ``n_robots`` robots (``robot_i/…``) and, if it has one, a payload (``payload/…``)."""
        m, n = model, n_robots
        qpos_adr = np.empty(n, dtype=int)
        dof_adr = np.empty(n, dtype=int)
        wheel_dof = np.empty((n, 2), dtype=int)
        wheel_qpos = np.empty((n, 2), dtype=int)
        actuator = np.empty((n, 2), dtype=int)
        for i in range(n):
            p = robot_prefix(i)
            root = m.joint(f"{p}root")
            qpos_adr[i], dof_adr[i] = root.qposadr[0], root.dofadr[0]
            for side, name in enumerate(("left", "right")):
                wheel_dof[i, side] = m.joint(f"{p}{name}_wheel").dofadr[0]
                wheel_qpos[i, side] = m.joint(f"{p}{name}_wheel").qposadr[0]
                actuator[i, side] = m.actuator(f"{p}{name}_wheel_motor").id
        # physics loop: a motor's controls are (position, speed, voltage) from its ctrladr on
        ctrl = m.actuator_ctrladr[actuator]
        payload_qpos = payload_dof = None
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "payload/root") >= 0:
            joint = m.joint("payload/root")
            payload_qpos, payload_dof = int(joint.qposadr[0]), int(joint.dofadr[0])
        return cls(
            qpos_adr=qpos_adr, dof_adr=dof_adr,
            pos=qpos_adr[:, None] + np.arange(3), quat=qpos_adr[:, None] + np.arange(3, 7),
            linvel=dof_adr[:, None] + np.arange(3), yawrate=dof_adr + 5,
            wheel_qpos=wheel_qpos, wheel_dof=wheel_dof, actuator=actuator,
            ctrl=ctrl, ctrl_speed=ctrl + 1, ctrl_voltage=ctrl + 2,
            slew_act=m.actuator_actadr[actuator],
            slew_prm=actuator.ravel() * m.actuator_dynprm.shape[1] + 7,
            payload_qpos=payload_qpos, payload_dof=payload_dof)


@dataclasses.dataclass(frozen=True, eq=False)
class RobotConstants(ReadOnlyArrays):
    """Per-robot constants of a control step that the robot types fix (``sim.robots``), as
    `MujocoSimulator` uses them (``sim.robot_constants``; equal in every copy of the same
    robots). Arrays over the robots in order, read-only.

    Attributes:
        wheel_limit: [N, 2] the firmware's wheel-speed limit [rad/s].
        turn_gain: [N, 2] (−L/2r, +L/2r): ω_l,r per unit yaw rate [rad/rad] (L the wheel
            separation, r the wheel radius).
        inv_radius: [N, 1] 1/r [1/m]: ω per unit forward speed.
        touch_reach: [N, N] the sum of two robots' body radii plus `TOUCH_MARGIN` [m] above the
            diagonal, −inf on and below it (`robots_may_touch`).
        touch_height: [N] each robot's top-plate height [m] (`robots_may_touch`).
    """

    wheel_limit: np.ndarray
    turn_gain: np.ndarray
    inv_radius: np.ndarray
    touch_reach: np.ndarray
    touch_height: np.ndarray


@dataclasses.dataclass(frozen=True, eq=False)
class MotorConstants(ReadOnlyArrays):
    """The motor and speed-loop constants of every wheel [N, 2] under the current conditions
    (``sim.motor_constants``). `MujocoSimulator.apply_conditions` replaces the record (a new
    object, never changed in place), so read it after the conditions are set; arrays are
    read-only.

    Attributes:
        kp_t: [N·m/rad] the physics loop's gain on θ_ref − θ (NaN with the discrete loop,
            whose PID is `WheelSpeedLoop`).
        kd_t: [N·m·s/rad] the physics loop's gain on ω_ref − ω (NaN with the discrete loop).
        motor_k: K [V·s/rad], the motor constant.
        r_over_k: R/K, with R the winding resistance [Ω] scaled by the torque scale.
        k_over_r: K/R, torque per volt [N·m/V].
        battery: V [V], the battery voltage (nominal times the voltage scale): the clamp.
    """

    kp_t: np.ndarray
    kd_t: np.ndarray
    motor_k: np.ndarray
    r_over_k: np.ndarray
    k_over_r: np.ndarray
    battery: np.ndarray

    def ramp_gains(self) -> tuple[np.ndarray, ...]:
        """(kp_t, kd_t, motor_k, r_over_k, k_over_r, battery): `ramp_start`'s gains, in its
        order."""
        return self.kp_t, self.kd_t, self.motor_k, self.r_over_k, self.k_over_r, self.battery


def wheel_references(command: np.ndarray, mode: str, constants: RobotConstants) -> np.ndarray:
    """Wheel-speed setpoints ω_ref [..., N, 2] (rad/s) for unicycle or wheel commands
    ``command`` [..., N, 2] (one world or a leading batch axis), clamped at the firmware's
    wheel-speed limit. Unicycle (v [m/s], ω [rad/s]): ω_l,r = (v ∓ ω L/2)/r, seed 001 (3.2),
    computed as ω·turn_gain + v·inv_radius; ``"wheels"``: the commanded wheel speeds. The same
    operations for any leading shape, so a batch gets each world's numbers bit for bit."""
    if mode == "unicycle":
        reference = command[..., 1:2] * constants.turn_gain
        reference += command[..., 0:1] * constants.inv_radius
    else:
        reference = command.copy()
    limit = constants.wheel_limit
    np.minimum(reference, limit, out=reference)
    np.maximum(reference, -limit, out=reference)
    return reference


def robots_may_touch(xy: np.ndarray, quat: np.ndarray, reach: np.ndarray, height: np.ndarray) -> np.ndarray:
    """Whether any two robots are close enough to touch, for poses of shape [..., N]:
    positions ``xy`` [..., N, 2], orientations ``quat`` [..., N, 4] (w, x, y, z), ``reach``
    [N, N] the sum of the two body radii plus `TOUCH_MARGIN` (inf on and below the
    diagonal), ``height`` [N] each robot's top-plate height [m]. False guarantees no
    robot-robot contact (every collision geom lies inside the robot's body radius and below
    its top plate); True only means MuJoCo's contacts must be read."""
    gap = xy[..., :, None, :] - xy[..., None, :, :]
    distance = np.sqrt(gap[..., 0] ** 2 + gap[..., 1] ** 2)
    tilt2 = quat[..., 1] ** 2 + quat[..., 2] ** 2  # sin²(φ/2)
    lean = height * (2.0 * np.sqrt(np.maximum(tilt2 * (1.0 - tilt2), 0.0)))  # h·sin φ
    return (distance < reach + lean[..., :, None] + lean[..., None, :]).any(axis=(-2, -1))


class MujocoSimulator(Simulator):
    """Contact-physics backend. See `formation_mj.physics.simulator.Simulator` for the interface.

    Args:
        placements: robots (type and initial pose) in order; robot i is ``robot_i/…``.
        control_dt: controller step [s]; a whole multiple of the physics timestep (and,
            with ``speed_loop = "discrete"``, of the speed-loop period).
        conditions: physical conditions (friction, payload, saturation, rates).
        payload: optional box on the plates of some robots.
        obstacles: static obstacles.
        seed: seed of the generator for any randomness (none in the physics itself).

    Attributes:
        physics_steps_per_control: physics steps in one control step.
        single_call: whether a control step is one ``mj_step(model, data,
            physics_steps_per_control)`` between `begin_step` and `end_step` (see there).
        index: `ModelIndex`, where each robot's state and inputs live in ``model``/``data``.
        robot_constants: `RobotConstants`, the per-robot constants the robot types fix.
        motor_constants: `MotorConstants` under the current conditions (a new record after
            `apply_conditions`).
        physics_dt: the physics timestep [s] (``model.opt.timestep``).
        warning_counts: [mjNWARNING] MuJoCo's warning counters of ``data`` (a view of
            ``data.warning.number``, re-bound by `reset` and on unpickling): any nonzero in a
            control step makes `end_step` raise. Read-only.
        voltage_gains: whether the physics loop's controller holds the gains of ``voltage``
            commands (kp_t = 0, kd_t = K²/R) rather than the speed PI's: the next wheel-speed
            command must go through `begin_step`, which switches back. Read-only.

    Stepping protocol for a batch stepper (`formation_mj.physics.batched_mujoco`), per copy
    and control step, on a `single_call` simulator:

    1. ``begin_step(command, mode)``; or, for ``"unicycle"``/``"wheels"`` commands with the
       physics loop and ``not voltage_gains``, the same computed by the caller (over a batch
       axis, bit for bit): ``start_step(mode)``, then ``reference = wheel_references(command,
       mode, robot_constants)``, ``start, clamped, beyond = ramp_start(reference,
       qpos[index.wheel_qpos], qvel[index.wheel_dof], act[index.slew_act], physics_dt,
       *motor_constants.ramp_gains())``, ``end, slew = ramp_end(reference, start,
       control_dt)`` and ``write_ramp(reference, start, clamped, beyond, end, slew)``.
    2. ``mujoco.mj_step(model, data, physics_steps_per_control)`` on this ``model``/``data``.
    3. ``count_physics_steps(physics_steps_per_control)``.
    4. ``end_step()``; it raises only if ``warning_counts.any()`` or ``monitor.check`` finds
       the state implausible, so a caller that has tested both (the monitor through
       `StateMonitor.watched_intervals`) may skip it for the copies where neither holds.
    """

    def __init__(self, placements: Sequence[RobotPlacement], control_dt: float,
                 conditions: Conditions | None = None, payload: PayloadSpec | None = None,
                 obstacles: Sequence[Obstacle] = (), seed: int = 0, range_sensors: bool = False):
        self.conditions = conditions or Conditions()
        self.placements = tuple(placements)
        self.robots = tuple(p.spec for p in self.placements)
        self.obstacles = tuple(obstacles)
        check_in_arena(self.placements)
        c = self.conditions
        self.physics_loop = c.speed_loop == "physics"
        if self.physics_loop:
            self.physics_steps_per_control = whole_multiple("control_dt", control_dt, c.physics_timestep,
                                                            "the physics timestep")
            # the loop runs every physics step: one "loop" of all the steps, for callers that
            # count mj_step calls as loops_per_control calls of steps_per_loop steps
            self.loops_per_control, self.steps_per_loop = 1, self.physics_steps_per_control
        else:
            self.loops_per_control = whole_multiple("control_dt", control_dt, c.speed_loop_period,
                                                    "the speed-loop period")
            self.steps_per_loop = c.physics_steps_per_speed_loop
            self.physics_steps_per_control = self.loops_per_control * self.steps_per_loop
        self.control_dt = float(control_dt)
        self.seed = seed
        self.scene = build_scene(self.placements, self.conditions, payload, obstacles,
                                 range_sensors=range_sensors, max_range=MAX_RANGE)
        self._range_sensors = range_sensors
        self.model = self.scene.model
        self.data = mujoco.MjData(self.model)
        self._index_model()
        self.speed_loop = WheelSpeedLoop(
            kp=self._per_wheel([r.speed_loop.kp for r in self.robots]),
            ki=self._per_wheel([r.speed_loop.ki for r in self.robots]),
            kd=self._per_wheel([r.speed_loop.kd for r in self.robots]),
            n_filter=self._per_wheel([r.speed_loop.derivative_filter for r in self.robots]),
            k_emf=self._per_wheel([r.motor.motor_constant for r in self.robots]),
            u_max=self._per_wheel([r.motor.voltage * c.voltage_scale for r in self.robots]),
            period=c.speed_loop_period)
        self.voltage_gains = False  # the physics loop's gains as compiled (speed commands)
        self._set_motor_parameters(c)
        self.reset()

    @property
    def single_call(self) -> bool:
        """True if every control step is one ``mj_step(model, data, physics_steps_per_control)``
        call with nothing between the physics steps: the physics loop, or the discrete loop
        at one update per control step. ``voltage`` commands are one call in any case."""
        return self.physics_loop or self.loops_per_control == 1

    # --- set-up ---------------------------------------------------------------------
    def _per_wheel(self, values) -> np.ndarray:
        return np.repeat(np.asarray(values, dtype=float)[:, None], 2, axis=1)

    def _index_model(self) -> None:
        """`index` and `robot_constants`, and the private indices of the readers."""
        m = self.model
        n = self.n_robots
        self.index = ix = ModelIndex.of(m, n)
        body = np.array([r.body_radius for r in self.robots])
        self._radius = np.array([r.wheel_radius for r in self.robots])
        self._signed_half_track = (np.array([r.wheel_separation / 2 for r in self.robots])[:, None]
                                   * np.array([-1.0, 1.0]))
        half_track = np.array([r.wheel_separation / 2 for r in self.robots])
        self.robot_constants = RobotConstants(
            wheel_limit=self._per_wheel([r.wheel_speed_limit for r in self.robots]),
            turn_gain=(half_track / self._radius)[:, None] * np.array([-1.0, 1.0]),
            inv_radius=1.0 / self._radius[:, None],
            touch_reach=np.where(np.triu(np.ones((n, n), dtype=bool), k=1),
                                 body[:, None] + body[None, :] + TOUCH_MARGIN, -np.inf),
            touch_height=np.array([r.top_plate_height for r in self.robots]))
        # geom id -> index of the robot it belongs to, -1 for the floor, payload, obstacles
        self._geom_robot = np.full(m.ngeom, -1, dtype=int)
        for i in range(n):
            root_body = m.joint(f"{robot_prefix(i)}root").bodyid[0]
            in_robot = [g for g in range(m.ngeom) if m.body_rootid[m.geom_bodyid[g]] == root_body]
            self._geom_robot[in_robot] = i
        self._geom_robot.flags.writeable = False
        if self.scene.model.nsensor and self._range_sensors_in(m):
            self._range_adr = np.array([[m.sensor(f"{robot_prefix(i)}{site}").adr[0] for site in RANGE_SITES]
                                        for i in range(n)])
        # geom id -> index of the obstacle it belongs to (a non-convex polygon has several
        # geoms), -1 for every other geom (collisions())
        self._geom_obstacle = np.full(m.ngeom, -1, dtype=int)
        for k, names in enumerate(self.scene.obstacle_geoms):
            for name in names:
                self._geom_obstacle[m.geom(name).id] = k
        # the site each robot's camera rays start from (its height), and ray buffers
        self._camera_site = np.array([m.site(f"{robot_prefix(i)}{CAMERA_SITE}").id for i in range(n)])
        self._ray_geom = np.zeros(1, dtype=np.int32)
        self._floor_geom = m.geom("floor").id
        self._castor_geoms = [g for g in range(m.ngeom) if m.geom(g).name.split("/")[-1].startswith("caster")
                              and (m.geom_contype[g] or m.geom_conaffinity[g])]
        self._payload_geom = None
        self._payload_sensors = None
        if self.scene.payload is not None:
            self._payload_geom = m.geom("payload/box").id
            body = m.geom_bodyid[self._payload_geom]
            self._payload_inertial = (float(m.body_mass[body]), m.body_inertia[body].copy())
            carriers = self.scene.payload.carriers or tuple(range(n))
            self._payload_sensors = [(c, m.sensor(f"payload_contact_{c}").adr[0]) for c in carriers]
        self.monitor = StateMonitor(
            self.robots, self.conditions, ix.qpos_adr, ix.dof_adr, ix.wheel_dof,
            payload_qpos=ix.payload_qpos, payload_dof=ix.payload_dof,
            payload_start_height=self.scene.payload_start_height)
        self.warning_counts = self.data.warning.number
        self.physics_dt = float(m.opt.timestep)
        self._bind_views()

    @staticmethod
    def _range_sensors_in(m: mujoco.MjModel) -> bool:
        return any(m.sensor_type[k] == mujoco.mjtSensor.mjSENS_RANGEFINDER for k in range(m.nsensor))

    # --- copying (pickle, deepcopy: environments are copied by vector wrappers) ---
    def __getstate__(self) -> dict:
        """Everything but the scene's `mujoco.MjSpec`, which cannot be pickled and which
        nothing reads after compilation. MjModel and MjData pickle exactly (warnings and the
        solver's warm start included), so a copy steps on bit for bit."""
        state = self.__dict__.copy()
        state["scene"] = dataclasses.replace(self.scene, spec=None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.warning_counts = self.data.warning.number  # a view into MjData: re-bind to the copy's
        self._bind_views()

    def _bind_views(self) -> None:
        """Views into this simulator's MjModel/MjData arrays for the per-step code (each
        attribute access through the bindings builds a new array object, ~0.5 µs); they
        must be re-bound whenever model or data are new objects (unpickling)."""
        self._qpos, self._qvel = self.data.qpos, self.data.qvel
        self._act, self._ctrl_all = self.data.act, self.data.ctrl
        self._dynprm = self.model.actuator_dynprm.reshape(-1)  # a view: dynprm is C-contiguous
        if not np.shares_memory(self._dynprm, self.model.actuator_dynprm):
            raise RuntimeError("actuator_dynprm is not contiguous: the slew limits would not reach MuJoCo")

    def reset(self, poses: np.ndarray | None = None) -> None:
        mujoco.mj_resetData(self.model, self.data)
        if poses is not None:
            self._place_robots(np.asarray(poses, dtype=float))
        mujoco.mj_forward(self.model, self.data)
        self.warning_counts = self.data.warning.number
        self.speed_loop.reset()
        self._voltage = np.zeros((self.n_robots, 2))
        self._saturated = np.zeros((self.n_robots, 2), dtype=bool)
        self._reference = np.zeros((self.n_robots, 2))  # ω_ref held by the physics loop [rad/s]
        self._held_lead = np.zeros((self.n_robots, 2))  # θ_ref − θ kept through voltage commands [rad]
        self._last_mode = "unicycle"
        self._readout_current = True  # motor_voltages/_saturated of the physics loop are up to date
        self._physics_steps = 0
        self._time_before, self._steps_before = 0.0, 0

    def _place_robots(self, poses: np.ndarray) -> None:
        """Put the robots at ``poses`` [N, 3] on the floor; a payload moves with its carriers'
        mean position, at its start height and orientation."""
        if poses.shape != (self.n_robots, 3) or not np.all(np.isfinite(poses)):
            raise ValueError(f"poses must be finite with shape ({self.n_robots}, 3), got {poses.shape}")
        qpos = self.data.qpos
        qpos[self.index.pos[:, 0]] = poses[:, 0]
        qpos[self.index.pos[:, 1]] = poses[:, 1]
        half = poses[:, 2] / 2.0
        quats = np.zeros((self.n_robots, 4))
        quats[:, 0], quats[:, 3] = np.cos(half), np.sin(half)
        qpos[self.index.quat] = quats
        if self.index.payload_qpos is not None:
            payload = self.scene.payload
            assert payload is not None  # a payload joint comes from the scene's payload
            carriers = list(payload.carriers or range(self.n_robots))
            qpos[self.index.payload_qpos:self.index.payload_qpos + 2] = poses[carriers, :2].mean(axis=0)

    def apply_conditions(self, conditions: Conditions) -> None:
        """Change the conditions that need no new model — friction of floor, castors and
        payload, payload mass, battery voltage and motor torque scale — in place (for
        per-episode randomization; a rebuild costs tens of milliseconds). Solver and rate
        settings need a new simulator: changing them raises `ConfigError`."""
        for name in ("physics_timestep", "speed_loop_rate", "speed_loop", "solver_iterations", "cone",
                     "impratio"):
            if getattr(conditions, name) != getattr(self.conditions, name):
                raise ConfigError(f"conditions.{name}", "cannot change on a built simulator; build a new one")
        m = self.model
        m.geom_friction[self._floor_geom, 0] = conditions.floor_friction
        m.geom_friction[self._castor_geoms, 0] = conditions.castor_friction
        m.dof_frictionloss[self.index.wheel_dof.ravel()] = conditions.wheel_stiction
        if self._payload_geom is not None:
            m.geom_friction[self._payload_geom, 0] = conditions.payload_friction
            # from the compiled values, not the current ones: repeated changes must not drift
            body = m.geom_bodyid[self._payload_geom]
            mass, inertia = self._payload_inertial
            m.body_mass[body] = conditions.payload_mass
            m.body_inertia[body] = inertia * (conditions.payload_mass / mass)
        self._set_motor_parameters(conditions)
        self.monitor.set_conditions(conditions)
        mujoco.mj_setConst(m, self.data)
        self.conditions = conditions

    def _set_motor_parameters(self, conditions: Conditions) -> None:
        """Battery voltage V = voltage_scale·V_nom [V] and resistance R/torque_scale [Ω] of
        every motor (gainprm[0] is R), and with the physics loop the controller's clamp
        Vmax = V (gainprm[7]) and gains (gainprm[4] kp_t, gainprm[6] kd_t, which depend on R:
        `SpeedLoopGains.physics_gains`). With the discrete loop the battery is the voltage
        input's ctrlrange."""
        m = self.model
        battery = self._per_wheel([r.motor.voltage * conditions.voltage_scale for r in self.robots])
        self.speed_loop.set_voltage_limit(battery)
        resistance = self._per_wheel([r.motor.resistance / conditions.torque_scale for r in self.robots])
        m.actuator_gainprm[self.index.actuator, 0] = resistance
        motor_k = self._per_wheel([r.motor.motor_constant for r in self.robots])
        kp_t = kd_t = np.full_like(motor_k, np.nan)  # (the discrete loop's PID is WheelSpeedLoop)
        if self.physics_loop:
            gains = [r.speed_loop.physics_gains(r.motor, conditions.torque_scale) for r in self.robots]
            kp_t = self._per_wheel([g[0] for g in gains])  # [N·m/rad] on θ_ref − θ
            kd_t = self._per_wheel([g[1] for g in gains])  # [N·m·s/rad] on ω_ref − ω
        self.motor_constants = MotorConstants(
            kp_t=kp_t, kd_t=kd_t, motor_k=motor_k,
            r_over_k=resistance / motor_k, k_over_r=motor_k / resistance,  # K/R: torque per volt [N·m/V]
            battery=battery)
        if self.physics_loop:
            if not np.all(kp_t > 0):
                raise ConfigError("robots", "the physics wheel-speed loop needs K_I > 0 for every robot type")
            m.actuator_gainprm[self.index.actuator, 7] = battery
            self._write_gains()
        else:
            m.actuator_ctrlrange[self.index.ctrl, 0] = -battery
            m.actuator_ctrlrange[self.index.ctrl, 1] = battery

    def _write_gains(self) -> None:
        """The physics loop's controller gains for the kind of command being held: the speed
        PI, or for voltage commands kp_t = 0 and kd_t = K²/R, which with ω_ref = 0 make the
        controller's drive voltage (R/K)(−K²/R ω) + K ω vanish, leaving the raw voltage input
        (MuJoCo's migration note for its controller redesign: add K²/R to kd)."""
        gainprm, actuator, mc = self.model.actuator_gainprm, self.index.actuator, self.motor_constants
        if self.voltage_gains:
            gainprm[actuator, 4] = 0.0
            gainprm[actuator, 6] = mc.motor_k * mc.k_over_r
        else:
            gainprm[actuator, 4] = mc.kp_t
            gainprm[actuator, 6] = mc.kd_t

    @property
    def time(self) -> float:
        return float(self.data.time)

    # --- stepping -------------------------------------------------------------------
    def wheel_references(self, command: np.ndarray, mode: CommandMode) -> np.ndarray:
        """Wheel-speed setpoints [N, 2] for a unicycle or wheel command, clamped at the
        firmware's wheel-speed limit: the module's `wheel_references` with this simulator's
        `robot_constants`. Unicycle: ω_l,r = (v ∓ ω L/2)/r, seed 001 (3.2)."""
        return wheel_references(command, mode, self.robot_constants)

    def _validated(self, command, mode: CommandMode) -> np.ndarray:
        command = np.asarray(command, dtype=float)
        if command.shape != (self.n_robots, 2):
            raise ValueError(f"command must have shape ({self.n_robots}, 2), got {command.shape}")
        if not math.isfinite(np.add.reduce(command, axis=None)):  # one reduction: NaN and ±inf both propagate
            raise ValueError(f"command contains NaN or infinite values: {command.tolist()}")
        if mode not in COMMAND_MODES:
            raise ValueError(f"unknown command mode {mode!r}; allowed: {', '.join(COMMAND_MODES)}")
        return command

    def step(self, command: np.ndarray, mode: CommandMode = "unicycle") -> None:
        if self.single_call or mode == "voltage":
            self.begin_step(command, mode)
            self._advance(self.physics_steps_per_control)
            self.end_step()
            return
        # the discrete loop, several updates per control step
        command = self._validated(command, mode)
        self.start_step(mode)
        d = self.data
        reference = wheel_references(command, mode, self.robot_constants)
        feedforward = self.speed_loop.k_emf * reference
        for _ in range(self.loops_per_control):
            self._voltage = self.speed_loop.update(reference, feedforward, d.qvel[self.index.wheel_dof],
                                                   self._saturated)
            d.ctrl[self.index.ctrl] = self._voltage
            self._advance(self.steps_per_loop)
        self.end_step()

    def begin_step(self, command: np.ndarray, mode: CommandMode = "unicycle") -> None:
        """First part of a control step for a batch stepper: validate ``command`` [N, 2]
        (see `Simulator.step`), write the ctrl (and, with the physics loop, the slew limits
        and setpoints) into this simulator's own ``model``/``data``, and record what
        `end_step` needs. The caller then runs ``mujoco.mj_step(sim.model, sim.data,
        sim.physics_steps_per_control)``, reports it with `count_physics_steps`, and calls
        `end_step`. Only for a `single_call` simulator (or a ``voltage`` command): the
        discrete loop with several updates per control step needs `step`."""
        command = self._validated(command, mode)
        if mode != "voltage" and not self.single_call:
            raise RuntimeError(f"the discrete speed loop runs {self.loops_per_control} updates per control "
                               "step here (speed_loop_rate above the control rate): use step()")
        self.start_step(mode)
        d = self.data
        ctrl = d.ctrl
        if mode == "voltage":
            battery = self.motor_constants.battery
            self._voltage = np.clip(command, -battery, battery)
            self._saturated |= self._voltage != command
            if self.physics_loop:
                self._begin_voltage()
                ctrl[self.index.ctrl_voltage] = self._voltage
            else:
                ctrl[self.index.ctrl] = self._voltage
        elif self.physics_loop:
            self._begin_physics_loop(wheel_references(command, mode, self.robot_constants))
        else:
            reference = wheel_references(command, mode, self.robot_constants)
            self._voltage = self.speed_loop.update(reference, self.speed_loop.k_emf * reference,
                                                   d.qvel[self.index.wheel_dof], self._saturated)
            ctrl[self.index.ctrl] = self._voltage

    def start_step(self, mode: CommandMode) -> None:
        """Open a control step in ``mode``: note the time and physics-step count that `end_step`
        reports a divergence against, and clear the saturation flags. `begin_step` calls it
        first; a batch stepper that writes the ramp itself calls it, then `write_ramp` (see
        the class docstring)."""
        self._time_before, self._steps_before = self.data.time, self._physics_steps
        self._saturated[:] = False
        self._last_mode = mode

    def _begin_voltage(self) -> None:
        """Physics loop, voltage command: switch the controller off (`_write_gains`), keep the
        setpoint where it is, and remember the lead θ_ref − θ for the next speed command."""
        d, ix = self.data, self.index
        if not self.voltage_gains:
            self._held_lead = d.act[ix.slew_act] - d.qpos[ix.wheel_qpos]
            self.voltage_gains = True
            self._write_gains()
        d.ctrl[ix.ctrl] = d.act[ix.slew_act]
        d.ctrl[ix.ctrl_speed] = 0.0
        self.model.actuator_dynprm[ix.actuator, 7] = _HOLD_SLEW
        self._readout_current = True

    def _begin_physics_loop(self, reference: np.ndarray) -> None:
        """Physics loop, wheel-speed setpoints ``reference`` [N, 2] (rad/s): ramp the position
        setpoint from θ_ref(t0) to θ_ref(t0) + ω_ref·control_dt at the slew limit |ω_ref|, with
        the velocity setpoint ω_ref. Anti-windup first (see the module docstring)."""
        ix = self.index
        if self.voltage_gains:  # back from voltage commands: the lead as it was left
            self.voltage_gains = False
            self._write_gains()
            self._act[ix.slew_act] = self._qpos[ix.wheel_qpos] + self._held_lead
            self._ctrl_all[ix.ctrl_voltage] = 0.0
        mc = self.motor_constants
        start, clamped, beyond = ramp_start(
            reference, self._qpos[ix.wheel_qpos], self._qvel[ix.wheel_dof], self._act[ix.slew_act],
            self.physics_dt, mc.kp_t, mc.kd_t, mc.motor_k, mc.r_over_k, mc.k_over_r, mc.battery)
        self.write_ramp(reference, start, bool(clamped), beyond)

    def write_ramp(self, reference: np.ndarray, start: np.ndarray, clamped: bool, beyond: np.ndarray,
                   end: np.ndarray | None = None, slew: np.ndarray | None = None) -> None:
        """Write `ramp_start`'s result for wheel-speed setpoints ``reference`` [N, 2]: the
        activation ``start`` (only if ``clamped``: a demand was beyond the clamp, and the
        ``beyond`` wheels count as saturated), the ramp's ``end`` θ_ref + ω_ref·control_dt
        and the speed setpoint into ctrl, and the ``slew`` limits (`ramp_end`; a batch
        stepper passes ``end`` and ``slew``, given together, computed for all its copies at
        once). Only in speed mode (``not voltage_gains``), after `start_step`; see the
        class docstring."""
        ix = self.index
        if clamped:
            self._act[ix.slew_act] = start
            self._saturated |= beyond
        if end is None or slew is None:  # (given together)
            end, slew = ramp_end(reference, start, self.control_dt)
        ctrl = self._ctrl_all
        ctrl[ix.ctrl] = end
        ctrl[ix.ctrl_speed] = reference
        self._dynprm[ix.slew_prm] = slew.reshape(-1)
        self._reference = reference
        self._readout_current = False

    def count_physics_steps(self, nstep: int) -> None:
        """Add ``nstep`` physics steps that a caller ran on ``data`` itself (a batch stepper
        between `begin_step` and `end_step`) to the count that `SimulationDiverged` reports;
        call it before `end_step`."""
        self._physics_steps += int(nstep)

    def end_step(self) -> None:
        """Last part of a control step: raise `SimulationDiverged` if MuJoCo warned during it
        or the state is implausible (`formation_mj.physics.monitor`)."""
        if np.logical_or.reduce(self.warning_counts, axis=None):  # (.any() without its Python layer)
            self._check_divergence(self._time_before)
        d = self.data
        implausible = self.monitor.check(d.qpos, d.qvel)
        if implausible is not None:
            raise SimulationDiverged(self._physics_steps, self.time, implausible)

    def _advance(self, nstep: int) -> None:
        mujoco.mj_step(self.model, self.data, nstep)
        self._physics_steps += nstep

    def _check_divergence(self, time_before: float) -> None:
        """Raise `SimulationDiverged` if MuJoCo warned during the last control step.

        On a bad acceleration MuJoCo resets the data (time back to 0) and carries on, so the
        state is finite but meaningless; the physics step that failed is recovered from how
        far time has run since that reset."""
        counts = self.data.warning.number
        names = [f"{WARNING_NAMES[k]} x{counts[k]}" for k in np.flatnonzero(counts)]
        dt = self.model.opt.timestep
        step, time = self._physics_steps, self.time
        expected = time_before + (step - self._steps_before) * dt
        if time < expected - dt / 2:  # MuJoCo reset the data: count the steps since then
            step = step - int(round(time / dt)) + 1  # 1-based index of the failing step
            time = time_before + (step - 1 - self._steps_before) * dt  # when it began
        raise SimulationDiverged(step, time, "MuJoCo warning " + ", ".join(names))

    # --- readers --------------------------------------------------------------------
    def robot_poses(self) -> np.ndarray:
        qpos = self.data.qpos
        poses = np.empty((self.n_robots, 3))
        poses[:, :2] = qpos[self.index.pos[:, :2]]
        poses[:, 2] = yaw_from_quat(qpos[self.index.quat])
        return poses

    def body_velocities(self) -> np.ndarray:
        qvel = self.data.qvel
        yaw = yaw_from_quat(self.data.qpos[self.index.quat])
        lin = qvel[self.index.linvel]
        out = np.empty((self.n_robots, 2))
        out[:, 0] = lin[:, 0] * np.cos(yaw) + lin[:, 1] * np.sin(yaw)
        out[:, 1] = qvel[self.index.yawrate]
        return out

    def robot_states(self) -> tuple[np.ndarray, np.ndarray]:
        """(`robot_poses`, `body_velocities`), the same numbers, the yaw computed once."""
        qpos, qvel, ix = self.data.qpos, self.data.qvel, self.index
        yaw = yaw_from_quat(qpos[ix.quat])
        poses = np.empty((self.n_robots, 3))
        poses[:, :2] = qpos[ix.pos[:, :2]]
        poses[:, 2] = yaw
        lin = qvel[ix.linvel]
        velocities = np.empty((self.n_robots, 2))
        velocities[:, 0] = lin[:, 0] * np.cos(yaw) + lin[:, 1] * np.sin(yaw)
        velocities[:, 1] = qvel[ix.yawrate]
        return poses, velocities

    def wheel_speeds(self) -> np.ndarray:
        return self.data.qvel[self.index.wheel_dof].copy()

    def wheel_angles(self) -> np.ndarray:
        return self.data.qpos[self.index.wheel_qpos].copy()

    def motor_voltages(self) -> np.ndarray:
        """The terminal voltage [V]: the discrete loop's held output or the voltage command
        (clipped); with the physics loop, the voltage its controller drives in the state at
        the end of the control step, the command held on, v = (R/K)(kp_t (θ_ref + ω_ref·dt
        − θ) + kd_t (ω_ref − ω)) + K ω, clamped at ±V (θ_ref one physics step dt ahead, as
        MuJoCo evaluates it)."""
        self._physics_readout()
        return self._voltage.copy()

    def motor_torques(self) -> np.ndarray:
        return self.data.actuator_force[self.index.actuator].copy()

    def motor_saturated(self) -> np.ndarray:
        """Whether the voltage hit the battery clamp in the last control step. With the
        physics loop MuJoCo keeps no record of the steps inside it: the clamp counts as hit
        if the controller's demand was beyond it at the start (after the new command) or is
        at or beyond it at the end of the step."""
        self._physics_readout()
        return self._saturated.copy()

    def _physics_readout(self) -> None:
        if self._readout_current:
            return
        d, ix = self.data, self.index
        self._voltage, at_clamp = controller_voltages(
            self._reference, d.qpos[ix.wheel_qpos], d.qvel[ix.wheel_dof], d.act[ix.slew_act],
            self.physics_dt, *self.motor_constants.ramp_gains())
        self._saturated |= at_clamp
        self._readout_current = True

    def slip_ratios(self) -> np.ndarray:
        velocity = self.body_velocities()
        ground = velocity[:, 1:2] * self._signed_half_track  # wheel centres' forward speed
        ground += velocity[:, 0:1]
        wheel = self.data.qvel[self.index.wheel_dof]
        wheel *= self._radius[:, None]
        scale = np.maximum(np.abs(wheel), np.abs(ground))
        moving = scale > SLIP_SPEED_FLOOR
        return np.where(moving, (wheel - ground) / np.where(moving, scale, 1.0), 0.0)

    def range_readings(self) -> np.ndarray:
        if not self._range_sensors:
            raise RuntimeError("this simulator was built without range sensors "
                               "(MujocoSimulator(..., range_sensors=True))")
        d = self.data.sensordata[self._range_adr]  # rangefinders report -1 when nothing is hit
        return np.where((d < 0) | (d > MAX_RANGE), MAX_RANGE, d)

    def _camera_point(self, i: int) -> np.ndarray:
        """Robot ``i``'s centre (x, y) at its sensor sites' height z [m], world frame."""
        x, y = self.data.qpos[self.index.pos[i, :2]]
        return np.array([x, y, self.data.site_xpos[self._camera_site[i], 2]])

    def line_of_sight(self, i: int, j: int) -> bool:
        """One `mujoco.mj_ray` from robot ``i``'s centre at its sensor height, horizontally
        towards robot ``j``'s centre, seeing obstacle geoms only (`OBSTACLE_RAY_GROUPS`):
        True unless it hits one before reaching robot j. An obstacle lower than the sensor
        height does not block."""
        start = self._camera_point(int(i))
        delta = self.data.qpos[self.index.pos[int(j), :2]] - start[:2]
        length = float(math.hypot(delta[0], delta[1]))
        if length == 0.0:
            return True
        direction = np.array([delta[0] / length, delta[1] / length, 0.0])
        hit = mujoco.mj_ray(self.model, self.data, start, direction, OBSTACLE_RAY_GROUPS, 1, -1,
                            self._ray_geom)
        return not 0.0 <= hit <= length

    def nearest_obstacle(self, i: int, bearing_min: float, bearing_max: float,
                         max_range: float) -> tuple[float, float]:
        """A fan of horizontal rays from robot ``i``'s centre at its sensor height, from
        ``bearing_min`` to ``bearing_max`` (both included) every `FAN_SPACING` or a little
        less, cast in one `mujoco.mj_multiRay` against the obstacle geoms: the shortest hit
        within ``max_range`` and its ray's bearing; (inf, nan) if no ray hits."""
        i = int(i)
        width = float(bearing_max) - float(bearing_min)
        if not width >= 0.0:
            raise ValueError(f"bearing_min {bearing_min} is above bearing_max {bearing_max}")
        nray = max(1, int(math.ceil(width / FAN_SPACING - 1e-9)) + 1)
        bearings = np.linspace(bearing_min, bearing_max, nray) if nray > 1 else np.array([bearing_min])
        theta = float(yaw_from_quat(self.data.qpos[self.index.quat[i]]))
        vec = np.zeros((nray, 3))
        vec[:, 0], vec[:, 1] = np.cos(theta + bearings), np.sin(theta + bearings)
        geomid = np.empty(nray, dtype=np.int32)
        dist = np.empty(nray)
        mujoco.mj_multiRay(self.model, self.data, self._camera_point(i), vec.ravel(), OBSTACLE_RAY_GROUPS,
                           1, -1, geomid, dist, None, nray, float(max_range))
        hit = (dist >= 0.0) & (dist <= max_range)
        if not hit.any():
            return math.inf, math.nan
        k = int(np.flatnonzero(hit)[np.argmin(dist[hit])])
        return float(dist[k]), float(bearings[k])

    def robot_tilts(self) -> np.ndarray:
        quat = self.data.qpos[self.index.quat]
        cos_tilt = 1.0 - 2.0 * (quat[:, 1] ** 2 + quat[:, 2] ** 2)
        return np.arccos(clip(cos_tilt, -1.0, 1.0))

    @property
    def geom_robot(self) -> np.ndarray:
        """[ngeom] read-only: the index of the robot each geom belongs to, -1 for the floor,
        the payload and obstacles (what `robot_contacts` reads contacts with)."""
        return self._geom_robot

    def robot_contacts(self) -> np.ndarray:
        """[N] bool, as `Simulator.robot_contacts`; MuJoCo's contact list is read only when
        two robots are close enough to touch (`robots_may_touch`), which they rarely are."""
        qpos, constants = self.data.qpos, self.robot_constants
        if not robots_may_touch(qpos[self.index.pos[:, :2]], qpos[self.index.quat], constants.touch_reach,
                                constants.touch_height):
            return np.zeros(self.n_robots, dtype=bool)
        return super().robot_contacts()

    def collisions(self) -> Collisions:
        """From the contacts of the last physics step: any geom of robot i against any geom
        of robot j or of obstacle k (the floor and the payload are not collisions)."""
        geoms = self.data.contact.geom[:self.data.ncon]
        robot = self._geom_robot[geoms]
        between = (robot[:, 0] >= 0) & (robot[:, 1] >= 0) & (robot[:, 0] != robot[:, 1])
        if not self.obstacles and not between.any():
            return NO_COLLISIONS
        obstacle = self._geom_obstacle[geoms]
        robot_pairs = {tuple(sorted(pair)) for pair in robot[between].tolist()}
        # a robot geom against an obstacle geom, in either order
        hits = np.concatenate([np.column_stack([robot[:, 0], obstacle[:, 1]]),
                               np.column_stack([robot[:, 1], obstacle[:, 0]])])
        hits = hits[(hits[:, 0] >= 0) & (hits[:, 1] >= 0)]
        obstacle_pairs = {tuple(pair) for pair in hits.tolist()}
        return Collisions(tuple(sorted(robot_pairs)), tuple(sorted(obstacle_pairs)))

    def payload_pose(self) -> np.ndarray | None:
        if self.index.payload_qpos is None:
            return None
        return self.data.qpos[self.index.payload_qpos:self.index.payload_qpos + 7].copy()

    def payload_tilt(self) -> float | None:
        pose = self.payload_pose()
        if pose is None:
            return None
        _, x, y = pose[3], pose[4], pose[5]
        return float(np.arccos(clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))

    def payload_contact_forces(self) -> np.ndarray | None:
        if self._payload_sensors is None:
            return None
        forces = np.zeros(self.n_robots)
        sensordata = self.data.sensordata
        for robot, adr in self._payload_sensors:
            # [found, fx, fy, fz] in the world frame: the force on the payload (body1) from
            # the plate (body2) points up; its z component is the carried weight.
            forces[robot] = -sensordata[adr + 3]
        return forces

    @property
    def payload_start_height(self) -> float | None:
        return self.scene.payload_start_height
