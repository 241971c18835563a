"""Plausibility of a physics state: what a blown-up simulation looks like before it is NaN.

A contact solver that did not converge can leave a finite state that no robot could reach —
a Burger at 1173 m/s, 235 m from where it started, its box thrown into the air — and MuJoCo
warns only once values are NaN or astronomically large. The MuJoCo backend runs
`StateMonitor.check` after every control step and raises `SimulationDiverged` with the
reason it returns; the kinematic backend applies the one check that means something for the
ideal unicycle, the arena (`arena_violation`).

The bounds, per run (units m, m/s, rad/s):

- **speed.** v_top = max_j r_j·ω0_j·max(voltage_scale, 1): the no-load speed of the
  fastest robot in the scene at the run's battery voltage (never below the nominal one, so
  that settling transients are not judged against a nearly flat battery). No robot's body
  origin may move faster than ``SPEED_MARGIN``·v_top, and no wheel faster than that at its
  rim (|ω| ≤ SPEED_MARGIN·v_top / r): a motor drives its wheel at most to its no-load
  speed; only the floor can back-drive it faster, when the robot is pushed, and then no
  faster than rolling at the pusher's speed. The margin 3 covers the hardest push there is,
  a heavy body hitting a light one elastically (twice its own speed), with half of that
  again to spare. Measured on violent legitimate runs (tests/test_plausibility.py): bodies
  peak at 1.37·v_top (two Burgers head-on at twice the nominal voltage), 1.01·v_top (one
  pushed by four), wheels at 1.06·ω0 (a Burger rammed by an MTracker).
- **arena.** The floor is a square of side ``2·ARENA_HALF_SIZE`` (50 m,
  `formation_mj.physics.world`; MuJoCo collides with a plane as if it were infinite, so the
  monitor says where it ends): a robot or the payload beyond |x| or |y| = 25 m has left it,
  as has anything higher than 25 m. The shipped scenarios stay within 14 m (seed 000
  Example 3).
- **sinking.** A robot's frame origin lies on the floor between its wheel contacts; soft
  contacts let it sink a little (0.3 mm nominal; 4.4 mm under a 200 kg box on five Burgers
  at rest, 8.7 mm while they are driven at random under it).
  Below ``SINK_FRACTION``·r (half the wheel radius: the wheel would roll on a radius off by
  half) it has sunk through the floor.
- **payload launched.** The plates cannot lift the box: more than ``PAYLOAD_RISE`` above
  its start height, or rising faster than the speed bound (no faster than the robots under
  it can move), it was thrown. Measured:
  at most 0.7 mm above the start and 0.09 m/s upward, dropped and caught included; but
  robots that climb each other in a crash rise by up to 8 cm (two s000_small head-on at
  twice the voltage), and a box on them with them, hence the 10 cm allowance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from formation_mj.errors import ConfigError
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.robots import RobotSpec
from formation_mj.physics.world import ARENA_HALF_SIZE, RobotPlacement

SPEED_MARGIN = 3.0  # bound / fastest no-load speed in the scene
SINK_FRACTION = 0.5  # of the wheel radius
PAYLOAD_RISE = 0.1  # m above the payload's start height
_UNBOUNDED = 1e9  # stands for "no bound" in the interval tables (finite: it is scaled)
_max = np.maximum.reduce


def robot_name(i: int) -> str:
    return f"robot_{i}"


def top_speed(robots: Sequence[RobotSpec], conditions: Conditions) -> float:
    """v_top [m/s]: the fastest no-load speed r·ω0 among ``robots`` at the run's battery
    voltage, at least the nominal one's."""
    return max(r.motor_speed_limit for r in robots) * max(conditions.voltage_scale, 1.0)


def speed_bound(robots: Sequence[RobotSpec], conditions: Conditions) -> float:
    """The bound [m/s] on any robot's body speed and wheel rim speed."""
    return SPEED_MARGIN * top_speed(robots, conditions)


def check_in_arena(placements: Sequence[RobotPlacement], half_size: float = ARENA_HALF_SIZE) -> None:
    """`ConfigError` naming the first robot placed beyond ``half_size`` (off the floor by
    default)."""
    where = "off the floor" if half_size == ARENA_HALF_SIZE else "outside the world"
    for i, p in enumerate(placements):
        if not (abs(p.x) <= half_size and abs(p.y) <= half_size):
            raise ConfigError(f"robots[{i}].pose", f"({p.x:g}, {p.y:g}) m is {where}; allowed "
                              f"|x|, |y| <= {half_size:g} m")


def arena_violation(x: np.ndarray, y: np.ndarray, what: str = "robot",
                    half_size: float = ARENA_HALF_SIZE) -> str | None:
    """Why the positions ``x``, ``y`` [m] (one per robot) are beyond ``half_size`` (the
    floor's edge by default), or None."""
    outside = np.flatnonzero(~((np.abs(x) <= half_size) & (np.abs(y) <= half_size)))
    if outside.size == 0:
        return None
    i = int(outside[0])
    name = robot_name(i) if what == "robot" else what
    edge = "the floor ends" if half_size == ARENA_HALF_SIZE else "the world ends"
    return (f"{name} left the arena: (x, y) = ({_metres(x[i])}, {_metres(y[i])}) m, {edge} at "
            f"|x|, |y| = {half_size:g} m")


def _metres(value: float) -> str:
    """Millimetres shown near the edge, where it matters; exponent notation once absurd."""
    return f"{value:.3f}" if abs(value) < 1e6 else f"{value:.3g}"


class StateMonitor:
    """The checks of this module on a MuJoCo state, read straight from ``qpos``/``qvel``.

    Args:
        robots: the robot types, in order.
        conditions: the run's conditions (voltage_scale enters the speed bound).
        root_qpos, root_dof: [N] qpos / dof addresses of each robot's free joint.
        wheel_dof: [N, 2] dof addresses of the (left, right) wheel hinges.
        payload_qpos, payload_dof: the payload's free-joint addresses, or None.
        payload_start_height: the payload's initial centre height [m], or None.

    `check` is on the hot path (once per control step): it gathers the watched coordinates
    into one vector and tests all of them against their intervals with four ufuncs. Speeds
    are tested there component by component against bound/√3, which admits no speed above
    the bound; only if something looks out of bounds does `_explain` compute the exact
    speeds and word the reason.
    """

    def __init__(self, robots: Sequence[RobotSpec], conditions: Conditions, root_qpos, root_dof,
                 wheel_dof, payload_qpos: int | None = None, payload_dof: int | None = None,
                 payload_start_height: float | None = None):
        self.robots = tuple(robots)
        self._root_qpos = np.asarray(root_qpos, dtype=int)
        self._root_dof = np.asarray(root_dof, dtype=int)
        self._wheel_dof = np.asarray(wheel_dof, dtype=int)
        self._payload: tuple[int, int, float] | None = None
        if payload_qpos is not None:
            assert payload_dof is not None and payload_start_height is not None  # given together
            self._payload = (int(payload_qpos), int(payload_dof), float(payload_start_height))
        self._radius = np.array([r.wheel_radius for r in self.robots])
        self.set_conditions(conditions)

    def set_conditions(self, conditions: Conditions) -> None:
        """Recompute the bounds for new conditions (the speed bound follows the battery)."""
        n = len(self.robots)
        a = ARENA_HALF_SIZE
        self.speed_bound = speed_bound(self.robots, conditions)
        self.wheel_bound = self.speed_bound / self._radius  # [N] rad/s
        self.sink_depth = SINK_FRACTION * self._radius  # [N] m
        # watched qpos entries: robot x, y, z, then the payload's x, y, z
        q_index = [self._root_qpos[:, None] + np.arange(3)]
        q_low = [np.column_stack([np.full(n, -a), np.full(n, -a), -self.sink_depth])]
        q_high = [np.column_stack([np.full(n, a), np.full(n, a), np.full(n, a)])]
        # watched qvel entries: robot linear velocity (world frame), wheel speeds, payload vz
        component = self.speed_bound / math.sqrt(3.0)
        v_index = [self._root_dof[:, None] + np.arange(3), self._wheel_dof]
        v_low = [np.full((n, 3), -component), -np.repeat(self.wheel_bound[:, None], 2, axis=1)]
        v_high = [np.full((n, 3), component), np.repeat(self.wheel_bound[:, None], 2, axis=1)]
        if self._payload is not None:
            qadr, dadr, start = self._payload
            self.payload_ceiling = start + PAYLOAD_RISE
            q_index.append(np.arange(qadr, qadr + 3))
            q_low.append(np.array([-a, -a, 0.0]))  # its centre below the floor: sunk through
            q_high.append(np.array([a, a, self.payload_ceiling]))
            v_index.append(np.array([dadr + 2]))
            v_low.append(np.array([-_UNBOUNDED]))  # falling is physics
            v_high.append(np.array([self.speed_bound]))
        flat = lambda parts: np.concatenate([np.ravel(p) for p in parts])  # noqa: E731
        self._q_index, self._v_index = flat(q_index).astype(int), flat(v_index).astype(int)
        low = np.concatenate([flat(q_low), flat(v_low)])
        high = np.concatenate([flat(q_high), flat(v_high)])
        self._centre = (high + low) / 2.0
        self._inv_half = 2.0 / (high - low)

    def watched_intervals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(qpos indices, qvel indices, centres, inverse half-widths) of the watched values,
        for a batch stepper that runs `check`'s pre-test over many worlds at once."""
        return self._q_index, self._v_index, self._centre, self._inv_half

    def check(self, qpos: np.ndarray, qvel: np.ndarray) -> str | None:
        """None if the state is plausible, else why not (naming the robot, the quantity, its
        value and the bound)."""
        # each watched value mapped onto [-1, 1] by its interval (np.take(out=) and
        # ndarray.max measured slower than fancy indexing and the bare reduce)
        watched = np.concatenate((qpos[self._q_index], qvel[self._v_index]))
        watched -= self._centre
        watched *= self._inv_half
        if _max(np.abs(watched, out=watched)) <= 1.0:  # False for NaN too
            return None
        return self._explain(qpos, qvel)

    def _explain(self, qpos: np.ndarray, qvel: np.ndarray) -> str | None:
        pos = qpos[self._root_qpos[:, None] + np.arange(3)]
        vel = qvel[self._root_dof[:, None] + np.arange(3)]
        wheels = qvel[self._wheel_dof]
        finite = np.isfinite(pos).all(axis=1) & np.isfinite(vel).all(axis=1) & np.isfinite(wheels).all(axis=1)
        if not finite.all():
            return f"{robot_name(int(np.argmin(finite)))} has a non-finite position or velocity"
        reason = arena_violation(pos[:, 0], pos[:, 1])
        if reason:
            return reason
        high = np.flatnonzero(pos[:, 2] > ARENA_HALF_SIZE)
        if high.size:
            i = int(high[0])
            return f"{robot_name(i)} left the arena upward: z = {_metres(pos[i, 2])} m"
        # each test names the worst offender: the one the blow-up started from, usually
        sunk = pos[:, 2] / self.sink_depth
        if sunk.min() < -1.0:
            i = int(np.argmin(sunk))
            return (f"{robot_name(i)} sank through the floor: z = {pos[i, 2]:.4g} m, below "
                    f"-{self.sink_depth[i]:.4g} m (half its wheel radius)")
        speed = np.linalg.norm(vel, axis=1)
        if speed.max() > self.speed_bound:
            i = int(np.argmax(speed))
            return (f"{robot_name(i)} body speed {speed[i]:.4g} m/s exceeds the bound "
                    f"{self.speed_bound:.3g} m/s ({SPEED_MARGIN:g} x the fastest no-load speed)")
        spin = np.abs(wheels) / self.wheel_bound[:, None]
        if spin.max() > 1.0:
            i, side = (int(k) for k in np.unravel_index(np.argmax(spin), spin.shape))
            return (f"{robot_name(i)} {('left', 'right')[side]} wheel speed {wheels[i, side]:.4g} rad/s "
                    f"exceeds the bound {self.wheel_bound[i]:.3g} rad/s ({SPEED_MARGIN:g} x the fastest "
                    "no-load speed at the wheel rim)")
        if self._payload is not None:
            qadr, dadr, start = self._payload
            x, y, z = qpos[qadr:qadr + 3]
            vz = qvel[dadr + 2]
            if not all(math.isfinite(value) for value in (x, y, z, vz)):
                return "the payload has a non-finite position or velocity"
            reason = arena_violation(np.array([x]), np.array([y]), what="the payload")
            if reason:
                return reason
            if z > self.payload_ceiling:
                return (f"payload launched upward: z = {z:.4g} m, more than {PAYLOAD_RISE:g} m above "
                        f"its start height {start:.4g} m")
            if z < 0.0:
                return f"payload sank through the floor: z = {z:.4g} m"
            if vz > self.speed_bound:
                return (f"payload launched upward at {vz:.4g} m/s, faster than the speed bound "
                        f"{self.speed_bound:.3g} m/s")
        return None  # only the component-wise pre-test fired: the exact speeds are fine
