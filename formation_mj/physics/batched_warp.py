"""B copies of one MuJoCo world stepped as ONE MuJoCo Warp model with ``nworld = B``.

What: `WarpMujocoBatch`, a `formation_mj.physics.batched.BatchedSimulator` on
``mujoco_warp``: the B copies of a task's MuJoCo world (the same robots, payload and
obstacles; the in-physics wheel-speed loop) are the B worlds of one Warp model, and a
control step is ``physics_steps_per_control`` calls of ``mujoco_warp.step`` for all of them.
Why: on a GPU one Warp model steps thousands of worlds in the same kernels, where CPU MuJoCo
steps them one after the other; on Warp's CPU device it runs too (slower than CPU MuJoCo,
docs/scaling.md), so CI checks it against the CPU batch without a GPU.

What changes per copy (per-world model fields, `PER_WORLD_FIELDS`): everything
`MujocoSimulator.apply_conditions` writes — floor, castor and payload friction
(``geom_friction``), payload mass and inertia (``body_mass``, ``body_inertia``, and what
``mj_setConst`` derives from them), battery voltage and motor torque scale (the dcmotor's
``actuator_gainprm``), wheel stiction (``dof_frictionloss``) — and the slew limit
``actuator_dynprm[:, 7]``, written every control step. One host `MujocoSimulator` (the
``template``, built by the task like any copy) computes them: a copy's new conditions are
applied to it and the rows of those fields copied into the copy's world, so the values are
the CPU backend's own.

A control step is the CPU backend's protocol (`MujocoSimulator`'s class docstring) over the
batch axis on the host, with its public pieces — `wheel_references`, `ramp_start` (the
anti-windup cut-back), `ramp_end` — then one upload each of ``ctrl``, ``act`` and the slew
limits, the physics steps on the device, and ONE bulk copy back: a kernel packs every
world's qpos, qvel, act, Warp's overflow flags and its robot-robot contacts (read from the
contact list on the device) into one [B, width] array. The readers (`MujocoStateReaders`,
shared with `formation_mj.physics.batched_mujoco.ThreadedMujocoBatch`) and the motor
voltages (`controller_voltages`) compute from that host copy with numpy across the batch.

Divergence, per copy as the CPU batch reports it: the plausibility monitor's pre-test
(`outside_intervals`) over the batch, and a Warp overflow (NaN or huge accelerations,
contact or constraint buffers full: the role of MuJoCo's warnings); only the suspect copies
get the monitor's worded check, and those copies' `SimulationDiverged` is returned.

Precision: Warp computes in float32, so a copy follows its CPU twin to a tolerance, not bit
for bit (tests/test_warp_vector.py states and checks it). Not supported (``ValueError``):
``voltage`` commands and the discrete wheel-speed loop (Python between physics steps).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import mujoco_warp as mjw
import numpy as np
import warp as wp

from formation_mj.errors import SimulationDiverged
from formation_mj.physics.batched import BatchedSimulator, check_commands
from formation_mj.physics.batched_mujoco import MujocoStateReaders, outside_intervals
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.mujoco_backend import (
    MujocoSimulator,
    controller_voltages,
    ramp_end,
    ramp_start,
    wheel_references,
)
from formation_mj.physics.simulator import CommandMode

# The model fields a copy's conditions (MujocoSimulator.apply_conditions, its mj_setConst
# included) or its control step change: one row per world on the device. A test checks
# that apply_conditions changes no other field that Warp's model has.
PER_WORLD_FIELDS = ("geom_friction", "body_mass", "body_inertia", "body_invweight0", "body_subtreemass",
                    "dof_frictionloss", "dof_invweight0", "actuator_gainprm", "actuator_dynprm")
# Warp's overflow flags that make a world's step meaningless (the solver's iteration limits
# are not among them: CPU MuJoCo does not warn about those either).
DIVERGED_FLAGS = {flag: flag.name for flag in (
    mjw.OverflowType.BADQACC, mjw.OverflowType.NEFC, mjw.OverflowType.NJMAX_NNZ,
    mjw.OverflowType.BROADPHASE, mjw.OverflowType.NARROWPHASE, mjw.OverflowType.CCD)}
_DIVERGED_MASK = int(sum(int(flag) for flag in DIVERGED_FLAGS))
# Contact buffers per world and robot: 38 contacts at most for five Burgers under the box
# (docs/scaling.md), about 8 per robot; twice that, and three constraint rows per contact
# (elliptic cone, condim 3) plus a wheel's friction-loss row.
CONTACTS_PER_ROBOT = 16


@wp.kernel
def _pack_state(qpos: wp.array2d(dtype=float), qvel: wp.array2d(dtype=float),  # type: ignore[valid-type]
                act: wp.array2d(dtype=float), overflow: wp.array(dtype=int),  # type: ignore[valid-type]
                nq: int, nv: int, na: int, out: wp.array2d(dtype=float)):  # type: ignore[valid-type]
    """out[w] = (qpos, qvel, act, overflow flags, zeros for the robots' contact flags)."""
    w, j = wp.tid()  # type: ignore[misc]  # (Warp's tid is an int tuple in a 2-d launch)
    if j < nq:
        out[w, j] = qpos[w, j]
    elif j < nq + nv:
        out[w, j] = qvel[w, j - nq]
    elif j < nq + nv + na:
        out[w, j] = act[w, j - nq - nv]
    elif j == nq + nv + na:
        out[w, j] = float(overflow[w])
    else:
        out[w, j] = 0.0


@wp.kernel
def _mark_contacts(nacon: wp.array(dtype=int), geom: wp.array(dtype=wp.vec2i),  # type: ignore[valid-type]
                   worldid: wp.array(dtype=int), geom_robot: wp.array(dtype=int),  # type: ignore[valid-type]
                   column: int, out: wp.array2d(dtype=float)):  # type: ignore[valid-type]
    """out[w, column + i] = 1 where a geom of robot i touches a geom of another robot."""
    k = wp.tid()
    if k >= nacon[0]:
        return
    g = geom[k]
    if g[0] < 0 or g[1] < 0:
        return
    a = geom_robot[g[0]]
    b = geom_robot[g[1]]
    if a >= 0 and b >= 0 and a != b:
        out[worldid[k], column + a] = 1.0
        out[worldid[k], column + b] = 1.0


@wp.kernel
def _keep_rows(keep: wp.array(dtype=int), saved: wp.array2d(dtype=float),  # type: ignore[valid-type]
               out: wp.array2d(dtype=float)):  # type: ignore[valid-type]
    """Rows of the worlds with ``keep`` set back to ``saved`` (copies not active in a step)."""
    w, j = wp.tid()  # type: ignore[misc]  # (Warp's tid is an int tuple in a 2-d launch)
    if keep[w] != 0:
        out[w, j] = saved[w, j]


@wp.kernel
def _put_rows(ids: wp.array(dtype=int), rows: wp.array2d(dtype=float),  # type: ignore[valid-type]
              out: wp.array2d(dtype=float)):  # type: ignore[valid-type]
    """out[ids[k]] = rows[k] (the start states of reset copies)."""
    k, j = wp.tid()  # type: ignore[misc]  # (Warp's tid is an int tuple in a 2-d launch)
    out[ids[k], j] = rows[k, j]


def warp_device(device: str | None) -> Any:
    """The Warp device named ``device`` ("cpu", "cuda", "cuda:0", …; None: Warp's default,
    the first GPU where there is one); ``ValueError`` for a name Warp does not have."""
    if device is not None and not isinstance(device, str):
        raise ValueError(f"a Warp device name (e.g. 'cpu', 'cuda:0') or None is needed, got {device!r}")
    try:
        return wp.get_device(device)
    except (RuntimeError, ValueError) as err:
        names = ", ".join(repr(str(d)) for d in wp.get_devices())
        raise ValueError(f"no Warp device {device!r} here (there are {names}): {err}") from None


class WarpMujocoBatch(MujocoStateReaders, BatchedSimulator):
    """``n_envs`` copies of ``template``'s world as the worlds of one MuJoCo Warp model.

    Args:
        template: a `MujocoSimulator` with the in-physics wheel-speed loop; the copies are its
            world (robots, payload, obstacles, control step), under conditions that
            `apply_conditions` sets per copy. The batch uses it as its host model (it is
            changed and reset by the batch; do not step it).
        n_envs: B, the number of worlds.
        device: the Warp device (`warp_device`; None: Warp's default).
        nconmax, njmax: contacts and constraint rows per world (default `CONTACTS_PER_ROBOT`
            per robot, three rows per contact and one per wheel); a world that needs more is
            reported diverged.
    """

    def __init__(self, template: MujocoSimulator, n_envs: int, device: str | None = None,
                 nconmax: int | None = None, njmax: int | None = None):
        if not isinstance(template, MujocoSimulator) or not template.physics_loop:
            raise ValueError("WarpMujocoBatch needs a MuJoCo simulator with the in-physics wheel-speed "
                             "loop (conditions.speed_loop = 'physics')")
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
        self.template = sim = template
        self.robots = tuple(sim.robots)
        self.control_dt = sim.control_dt
        self.device = warp_device(device)
        self._b = b = int(n_envs)
        self.nstep = sim.physics_steps_per_control
        self.physics_dt = sim.physics_dt
        self.index = ix = sim.index
        self.use_index(ix)
        model = sim.model
        self._nq, self._nv, self._na = model.nq, model.nv, model.na
        n = self.n_robots
        self.nconmax = nconmax or CONTACTS_PER_ROBOT * n
        self.njmax = njmax or 3 * self.nconmax + 2 * n
        # host copies of the per-world fields, [B, ...] as MuJoCo shapes them
        self._fields = {name: np.repeat(getattr(model, name)[None], b, axis=0) for name in PER_WORLD_FIELDS}
        self._dynprm = self._fields["actuator_dynprm"].reshape(b, -1)  # a view: slew_prm indexes it
        self._dirty = set(PER_WORLD_FIELDS)
        self._conditions = [sim.conditions] * b
        gains = sim.motor_constants.ramp_gains()
        self._gains = [np.repeat(g[None], b, axis=0) for g in gains]
        _, _, centre, inv_half = sim.monitor.watched_intervals()
        self._centre, self._inv_half = np.repeat(centre[None], b, 0), np.repeat(inv_half[None], b, 0)
        with wp.ScopedDevice(self.device):
            self.m = mjw.put_model(model, batch_sizes={name: b for name in PER_WORLD_FIELDS})
            self.m.opt.warn_overflow = 0  # reported per copy as a divergence instead of printed
            self.d = mjw.put_data(model, sim.data, nworld=b, nconmax=self.nconmax, njmax=self.njmax)
            self._width = self._nq + self._nv + self._na + 1 + n
            self._packed = wp.zeros((b, self._width), dtype=float)
            self._geom_robot = wp.array(sim.geom_robot.astype(np.int32), dtype=int)
        self._graph: Any = None  # a CUDA graph of one control step's physics, captured on first use
        self._ctrl = np.zeros((b, model.nu))
        self._reference = np.zeros((b, n, 2))
        self._saturated = np.zeros((b, n, 2), dtype=bool)
        self._voltage = np.zeros((b, n, 2))
        self._readout_current = np.ones(b, dtype=bool)
        self._steps = np.zeros(b, dtype=np.int64)  # physics steps since each copy's reset
        self._unpack(self._download())

    # --- the batch's state on the host ---------------------------------------------------
    @property
    def n_envs(self) -> int:
        return self._b

    def _download(self) -> np.ndarray:
        """Every world's state packed on the device, then ONE copy to the host [B, width]."""
        d = self.d
        with wp.ScopedDevice(self.device):
            wp.launch(_pack_state, dim=(self._b, self._width),
                      inputs=[d.qpos, d.qvel, d.act, d.overflow, self._nq, self._nv, self._na],
                      outputs=[self._packed])
            column = self._nq + self._nv + self._na + 1
            wp.launch(_mark_contacts, dim=d.naconmax,
                      inputs=[d.nacon, d.contact.geom, d.contact.worldid, self._geom_robot, column],
                      outputs=[self._packed])
            d.overflow.zero_()
            return self._packed.numpy().astype(np.float64)

    def _unpack(self, packed: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Host state (qpos, qvel, act, overflow flags, contact flags) from ``packed``: every
        copy, or only the copies ``rows`` (the others keep theirs)."""
        a, v, c = self._nq, self._nq + self._nv, self._nq + self._nv + self._na
        if rows is None:
            self._q, self._v, self._a = packed[:, :a], packed[:, a:v], packed[:, v:c]
            self._overflow = packed[:, c].astype(np.int64)
            self._touching = packed[:, c + 1:] > 0.5
            return
        self._q[rows], self._v[rows], self._a[rows] = packed[rows, :a], packed[rows, a:v], packed[rows, v:c]
        self._overflow[rows] = packed[rows, c].astype(np.int64)
        self._touching[rows] = packed[rows, c + 1:] > 0.5

    def _gathered(self) -> tuple[np.ndarray, np.ndarray]:
        return self._q, self._v

    # --- conditions and resets -----------------------------------------------------------
    def conditions(self, env_id: int) -> Conditions:
        return self._conditions[env_id]

    def apply_conditions(self, env_id: int, conditions: Conditions) -> None:
        """The template takes ``conditions`` (`MujocoSimulator.apply_conditions`: what needs a
        new model raises `ConfigError`), then its rows of `PER_WORLD_FIELDS`, motor constants
        and monitor intervals become copy ``env_id``'s (uploaded before the next step)."""
        if conditions == self._conditions[env_id]:
            return
        sim = self.template
        if conditions != sim.conditions:
            sim.apply_conditions(conditions)
        for name in PER_WORLD_FIELDS:
            self._fields[name][env_id] = getattr(sim.model, name)
        self._dirty.update(PER_WORLD_FIELDS)
        for stacked, value in zip(self._gains, sim.motor_constants.ramp_gains()):
            stacked[env_id] = value
        _, _, centre, inv_half = sim.monitor.watched_intervals()
        self._centre[env_id], self._inv_half[env_id] = centre, inv_half
        self._conditions[env_id] = conditions

    def reset(self, env_ids: Sequence[int], poses: np.ndarray) -> None:
        """Copies ``env_ids`` back to time 0 at rest, robots at ``poses``: the template is reset
        there (`MujocoSimulator.reset`, on the CPU), its qpos becomes those worlds' (Warp's
        ``reset_data`` clears the rest of their data), and its contacts their contact flags."""
        ids = np.asarray(env_ids, dtype=int)
        if not ids.size:
            return
        poses = np.asarray(poses, dtype=float)
        sim = self.template
        starts = np.empty((len(ids), self._nq), dtype=np.float32)
        touching = np.empty((len(ids), self.n_robots), dtype=bool)
        for k in range(len(ids)):
            sim.reset(poses[k])
            starts[k] = sim.data.qpos
            touching[k] = sim.robot_contacts()
        mask = np.zeros(self._b, dtype=bool)
        mask[ids] = True
        with wp.ScopedDevice(self.device):
            mjw.reset_data(self.m, self.d, reset=wp.array(mask, dtype=bool))
            wp.launch(_put_rows, dim=(len(ids), self._nq),
                      inputs=[wp.array(ids.astype(np.int32), dtype=int), wp.array(starts, dtype=float)],
                      outputs=[self.d.qpos])
        self._q[ids] = starts
        self._v[ids] = 0.0
        self._a[ids] = 0.0
        self._overflow[ids] = 0
        self._touching[ids] = touching
        self._ctrl[ids] = 0.0
        self._reference[ids] = 0.0
        self._saturated[ids] = False
        self._voltage[ids] = 0.0
        self._readout_current[ids] = True
        self._steps[ids] = 0

    # --- stepping --------------------------------------------------------------------------
    def step(self, commands, mode: CommandMode = "unicycle", active=None):
        commands = check_commands(commands, self._b, self.n_robots)
        if mode not in ("unicycle", "wheels"):
            raise ValueError(f"the Warp batch steps 'unicycle' and 'wheels' commands only, got {mode!r}")
        moving = np.ones(self._b, dtype=bool) if active is None else np.asarray(active, dtype=bool).copy()
        if not moving.any():
            return [None] * self._b
        sim, ix = self.template, self.index
        # the control-step protocol of MujocoSimulator over the batch axis (its class docstring)
        reference = wheel_references(commands, mode, sim.robot_constants)
        start, clamped, beyond = ramp_start(reference, self._q[:, ix.wheel_qpos], self._v[:, ix.wheel_dof],
                                            self._a[:, ix.slew_act], self.physics_dt, *self._gains)
        end, slew = ramp_end(reference, start, self.control_dt)
        act = self._a.copy()
        rewrite = clamped & moving
        columns = ix.slew_act.ravel()
        act[np.ix_(np.flatnonzero(rewrite), columns)] = start[rewrite].reshape(-1, columns.size)
        ctrl = self._ctrl
        ctrl[:, ix.ctrl] = end
        ctrl[:, ix.ctrl_speed] = reference
        ctrl[:, ix.ctrl_voltage] = 0.0
        self._dynprm[:, ix.slew_prm] = slew.reshape(self._b, -1)
        self._dirty.add("actuator_dynprm")
        self._saturated[moving] = False
        self._saturated[rewrite] |= beyond[rewrite]
        self._reference[moving] = reference[moving]
        self._readout_current[moving] = False
        self._upload(ctrl, act)
        self._physics(None if active is None else ~moving)
        packed = self._download()
        self._unpack(packed, None if active is None else np.flatnonzero(moving))
        self._steps[moving] += self.nstep
        return self._diverged(moving)

    def _upload(self, ctrl: np.ndarray, act: np.ndarray) -> None:
        m, d = self.m, self.d
        for name in self._dirty:
            getattr(m, name).assign(self._fields[name].astype(np.float32))
        self._dirty.clear()
        d.ctrl.assign(ctrl.astype(np.float32))
        d.act.assign(act.astype(np.float32))

    def _physics(self, held: np.ndarray | None) -> None:
        """``nstep`` Warp steps of every world; the worlds ``held`` (bool [B]; copies not
        active) are put back where they were (state, warm start, clock) afterwards. On a
        CUDA device the steps run as one captured graph (not run here: no GPU, docs/scaling.md)."""
        d = self.d
        with wp.ScopedDevice(self.device):
            saved = None
            if held is not None and held.any():
                saved = [(wp.clone(a), a) for a in (d.qpos, d.qvel, d.act, d.qacc_warmstart)]
                saved.append((wp.clone(d.time).reshape((self._b, 1)), d.time.reshape((self._b, 1))))
            if self.device.is_cuda:
                if self._graph is None:
                    self._steps_loop()  # loads the kernels; a graph is captured from the second step
                    self._graph = False
                elif self._graph is False:
                    with wp.ScopedCapture() as capture:
                        self._steps_loop()
                    self._graph = capture.graph
                    wp.capture_launch(self._graph)
                else:
                    wp.capture_launch(self._graph)
            else:
                self._steps_loop()
            if saved is not None and held is not None:
                keep = wp.array(held.astype(np.int32), dtype=int)
                for copy, target in saved:
                    wp.launch(_keep_rows, dim=target.shape, inputs=[keep, copy], outputs=[target])

    def _steps_loop(self) -> None:
        for _ in range(self.nstep):
            mjw.step(self.m, self.d)

    def _diverged(self, moving: np.ndarray) -> list[SimulationDiverged | None]:
        """Per copy, the `SimulationDiverged` of this step: a Warp overflow flag, or the
        plausibility monitor (its pre-test over the batch, its worded check for the suspects)."""
        q_index, v_index, _, _ = self.template.monitor.watched_intervals()
        flagged = (self._overflow & _DIVERGED_MASK) != 0
        suspects = moving & (flagged | outside_intervals(self._q, self._v, q_index, v_index,
                                                          self._centre, self._inv_half))
        result: list[SimulationDiverged | None] = [None] * self._b
        monitor = self.template.monitor
        for b in np.flatnonzero(suspects):
            step, time = int(self._steps[b]), float(self._steps[b] * self.physics_dt)
            if flagged[b]:
                names = [name for flag, name in DIVERGED_FLAGS.items() if self._overflow[b] & int(flag)]
                result[b] = SimulationDiverged(step, time, "MuJoCo Warp overflow " + ", ".join(names))
                continue
            monitor.set_conditions(self._conditions[b])
            reason = monitor.check(self._q[b], self._v[b])
            if reason is not None:
                result[b] = SimulationDiverged(step, time, reason)
        if suspects.any():
            monitor.set_conditions(self.template.conditions)
        return result

    # --- readers (the rest: MujocoStateReaders) -----------------------------------------------
    def times(self) -> np.ndarray:
        return self._steps * self.physics_dt

    def _readout(self) -> None:
        """The physics loop's voltages and clamp flags at the end of the step
        (`controller_voltages`, as `MujocoSimulator.motor_voltages`) for the copies stepped
        since the last readout."""
        stale = ~self._readout_current
        if not stale.any():
            return
        ix = self.index
        voltage, at_clamp = controller_voltages(self._reference, self._q[:, ix.wheel_qpos],
                                                self._v[:, ix.wheel_dof], self._a[:, ix.slew_act],
                                                self.physics_dt, *self._gains)
        self._voltage[stale] = voltage[stale]
        self._saturated[stale] |= at_clamp[stale]
        self._readout_current[:] = True

    def motor_voltages(self) -> np.ndarray:
        self._readout()
        return self._voltage.copy()

    def motor_saturated(self) -> np.ndarray:
        self._readout()
        return self._saturated.copy()

    def robot_contacts(self) -> np.ndarray:
        """[B, N]: a geom of the robot touches a geom of another robot in the contacts of the
        last physics step (found on the device)."""
        return self._touching.copy()
