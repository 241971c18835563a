"""B MuJoCo worlds stepped together, their physics in C threads without the GIL.

Each copy is a full `MujocoSimulator` (its own model, so per-copy conditions can differ, and
its own data). A control step is, per copy, ``begin_step`` (the command checked and
written into ``ctrl``, a few microseconds of Python), one ``mujoco.mj_step(model, data,
nstep)`` call — issued from ``threads`` threads, the calling one and ``threads − 1`` pool
workers, each taking the next copy when done with one, the copies that cost most at their
last step first (a static split left one thread idle while the other finished, and waiting
on a pool cost the calling thread a wake-up per step); MuJoCo's Python bindings release the
GIL inside ``mj_step``, so the copies run in parallel — and ``end_step`` (the divergence
and plausibility checks). The readers gather
every copy's ``qpos``/``qvel`` once and compute poses, velocities and tilts with numpy
across the batch, by the same formulas as `MujocoSimulator`'s readers, so copy b equals a
single simulator stepped with the same commands bit for bit.

Why threads over ``mujoco.rollout``: rollout copies the full state (and the solver's warm
start) in and out of its thread-local data on every call and records the state of every
physics step; here each copy keeps its own ``MjData`` between control steps and nothing is
copied. Measured (benchmarks/vector_env_speed.py (3), 32 copies × 20 physics steps, two
runs): the same time with one thread (rollout 0.94–1.01× of this), and with two threads
1.70–2.02× one against rollout's 1.77–1.89× — no better, with copies to keep in step.

Only the in-physics wheel-speed loop (``Conditions.speed_loop = "physics"``, one
``mj_step`` call per control step) can be stepped this way; a batch of copies under the
discrete loop of seed 001 (3.10), which needs Python between physics steps, is a
`formation_mj.physics.batched.SimulatorBatch`.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from formation_mj.errors import SimulationDiverged
from formation_mj.maths import yaw_from_quat
from formation_mj.physics.batched import SimulatorBatch, check_commands
from formation_mj.physics.mujoco_backend import (
    ModelIndex,
    MujocoSimulator,
    ramp_end,
    ramp_start,
    robots_may_touch,
    wheel_references,
)
from formation_mj.physics.simulator import CommandMode


def outside_intervals(qpos: np.ndarray, qvel: np.ndarray, q_index: np.ndarray, v_index: np.ndarray,
                      centre: np.ndarray, inv_half: np.ndarray) -> np.ndarray:
    """[B] bool: the plausibility monitor's pre-test over a batch (`StateMonitor.check` can
    only find something where it is True): any watched qpos/qvel entry of a copy outside its
    interval, ``centre`` ± 1/``inv_half`` [B, W] (`StateMonitor.watched_intervals`), or NaN."""
    watched = np.concatenate((qpos[:, q_index], qvel[:, v_index]), axis=1)
    watched -= centre
    watched *= inv_half
    return ~(np.abs(watched).max(axis=1) <= 1.0)  # True for NaN too


class MujocoStateReaders:
    """The batch readers of a MuJoCo model's state: poses, velocities, wheel speeds and tilts
    of the robots and the payload's pose, computed with numpy across the batch from every
    copy's qpos [B, nq] and qvel [B, nv] (``_gathered``), by the same formulas as
    `MujocoSimulator`'s readers. A batch takes the index attributes from its `ModelIndex`
    (`use_index`); `ThreadedMujocoBatch` and
    `formation_mj.physics.batched_warp.WarpMujocoBatch` share them."""

    _pos_idx: np.ndarray
    _quat_idx: np.ndarray
    _linvel_idx: np.ndarray
    _yawrate_idx: np.ndarray
    _wheel_dof: np.ndarray
    _payload_qpos: int | None

    def _gathered(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def use_index(self, index: ModelIndex) -> None:
        """Take the reader indices from ``index`` (the copies' common `ModelIndex`)."""
        self._pos_idx, self._quat_idx = index.pos, index.quat
        self._linvel_idx, self._yawrate_idx = index.linvel, index.yawrate
        self._wheel_dof = index.wheel_dof
        self._payload_qpos = index.payload_qpos

    def _qpos(self) -> np.ndarray:
        return self._gathered()[0]

    def robot_poses(self):
        qpos = self._qpos()
        poses = np.empty((len(qpos), len(self._pos_idx), 3))
        poses[..., :2] = qpos[:, self._pos_idx[:, :2]]
        poses[..., 2] = yaw_from_quat(qpos[:, self._quat_idx])
        return poses

    def body_velocities(self):
        qpos, qvel = self._gathered()
        yaw = yaw_from_quat(qpos[:, self._quat_idx])
        lin = qvel[:, self._linvel_idx]
        out = np.empty((len(qpos), len(self._pos_idx), 2))
        out[..., 0] = lin[..., 0] * np.cos(yaw) + lin[..., 1] * np.sin(yaw)
        out[..., 1] = qvel[:, self._yawrate_idx]
        return out

    def wheel_speeds(self):
        return self._gathered()[1][:, self._wheel_dof]

    def robot_tilts(self):
        quat = self._qpos()[:, self._quat_idx]
        cos_tilt = 1.0 - 2.0 * (quat[..., 1] ** 2 + quat[..., 2] ** 2)
        return np.arccos(np.clip(cos_tilt, -1.0, 1.0))

    def payload_poses(self):
        if self._payload_qpos is None:
            return None
        a = self._payload_qpos
        return self._gathered()[0][:, a:a + 7].copy()

    def payload_tilts(self):
        pose = self.payload_poses()
        if pose is None:
            return None
        x, y = pose[:, 4], pose[:, 5]
        return np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))


class ThreadedMujocoBatch(MujocoStateReaders, SimulatorBatch):
    """B `MujocoSimulator` copies whose physics runs in ``threads`` C threads.

    Args:
        simulators: the copies (same robots, control step, and the in-physics speed loop).
        threads: worker threads for the physics (1: the calling thread steps every copy).
    """

    # every copy is checked to be a MujocoSimulator in __init__ (list is invariant: an ignore)
    sims: list[MujocoSimulator]  # type: ignore[assignment]

    def __init__(self, simulators: Sequence[MujocoSimulator], threads: int = 1):
        super().__init__(simulators)
        for b, sim in enumerate(self.sims):
            if not isinstance(sim, MujocoSimulator) or not sim.single_call:
                raise ValueError(f"copy {b}: ThreadedMujocoBatch needs MuJoCo simulators with the "
                                 "in-physics wheel-speed loop (conditions.speed_loop = 'physics'); "
                                 "use SimulatorBatch for the discrete loop")
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
        self.threads = threads
        first = self.sims[0]
        self.nstep = first.physics_steps_per_control
        self._pool: ThreadPoolExecutor | None = None
        self._pool_size = 0  # its workers: threads − 1 (the calling thread is one of the threads)
        # (qpos [B, nq], qvel [B, nv]) of every copy, stacked once after a step for all the
        # readers; a copy's data written directly (not through step/reset) is seen at the
        # next step
        self._state: tuple[np.ndarray, np.ndarray] | None = None
        # (qpos, qvel) arrays the workers fill during a step
        self._buffers: tuple[np.ndarray, np.ndarray] | None = None
        self._constants = None  # (the copies' conditions, their gains and monitor intervals)
        # every copy has the same model structure: one index (and robot constants) serves all
        self.index = first.index
        self.use_index(first.index)
        # perf_counter stamps for benchmarks/batch_scaling.py's profile, None: none taken. Per
        # step: ("step", enter, physics submitted, physics returned, leave); per share of
        # copies: ("share", start, end)
        self.timeline: list[tuple] | None = None
        # each copy's physics time at its last step under several threads [s]: the costliest
        # go first
        self._cost = np.zeros(self.n_envs)

    # --- copying: the thread pool is not copied, the copy makes its own ----------------
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_pool"] = None
        return state

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    # --- stepping ---------------------------------------------------------------------
    def _step_share(self, share: Sequence[tuple[int, MujocoSimulator]]) -> None:
        """Step copies ``(b, sim)``; each copy's new qpos and qvel go into the batch's arrays
        right after its step, while they are still in the cache (stacking them afterwards,
        once the other copies' physics has run, read them cold)."""
        nstep = self.nstep
        assert self._buffers is not None  # set by step before it steps the shares
        qpos, qvel = self._buffers
        timeline = self.timeline
        start = time.perf_counter() if timeline is not None else 0.0
        for b, sim in share:
            data = sim.data
            mujoco.mj_step(sim.model, data, nstep)
            qpos[b] = data.qpos
            qvel[b] = data.qvel
        if timeline is not None:
            timeline.append(("share", start, time.perf_counter()))

    def _pull(self, work: Sequence[tuple[int, MujocoSimulator]], take) -> None:
        """Step copies of ``work`` one at a time, the next one ``take()`` gives (an index into
        ``work``; ``itertools.count``'s next, atomic under the GIL) until it runs past the end,
        each copy's state stored as in `_step_share` and its physics time kept in ``_cost``."""
        nstep = self.nstep
        assert self._buffers is not None
        qpos, qvel = self._buffers
        cost, clock, n = self._cost, time.perf_counter, len(work)
        timeline = self.timeline
        start = clock()
        k = take()
        while k < n:
            b, sim = work[k]
            data = sim.data
            before = clock()
            mujoco.mj_step(sim.model, data, nstep)
            cost[b] = clock() - before
            qpos[b] = data.qpos
            qvel[b] = data.qvel
            k = take()
        if timeline is not None:
            timeline.append(("share", start, clock()))

    def _run_shares(self, work: Sequence[tuple[int, MujocoSimulator]]) -> None:
        """The copies of ``work`` stepped by ``threads`` threads, the calling one among them
        (one fewer hand-off than waiting for a pool): each thread takes the next copy when
        it is done with one, the copies that cost most at their last step first, so the
        threads finish together. Which thread steps a copy changes none of its bits."""
        order = sorted(work, key=lambda item: -self._cost[item[0]])
        take = itertools.count().__next__
        if self._pool is None or self._pool_size != self.threads - 1:  # (threads may be set anew)
            self.close()
            self._pool = ThreadPoolExecutor(max_workers=self.threads - 1, thread_name_prefix="mj_step")
            self._pool_size = self.threads - 1
        pool = self._pool
        helpers = [pool.submit(self._pull, order, take) for _ in range(self.threads - 1)]
        self._pull(order, take)
        for helper in helpers:
            helper.result()

    def step(self, commands, mode="unicycle", active=None):
        timeline = self.timeline
        enter = time.perf_counter() if timeline is not None else 0.0
        commands = check_commands(commands, self.n_envs, self.n_robots)
        chosen = np.arange(self.n_envs) if active is None else np.flatnonzero(active)
        moving = [self.sims[b] for b in chosen]
        self._state = None  # read the copies afresh: nothing may have written them since
        self._begin(moving, chosen, commands[chosen], mode)
        qpos, qvel = self._gathered()  # every copy as it is; the moving ones are overwritten
        self._buffers = (qpos.copy(), qvel.copy())
        work = list(zip(chosen.tolist(), moving))
        submitted = time.perf_counter() if timeline is not None else 0.0
        if self.threads == 1 or len(moving) < 2:
            self._step_share(work)
        else:
            self._run_shares(work)
        returned = time.perf_counter() if timeline is not None else 0.0
        self._state, self._buffers = self._buffers, None
        diverged: list[SimulationDiverged | None] = [None] * self.n_envs
        for sim in moving:
            sim.count_physics_steps(self.nstep)
        for k in self._suspects(moving, chosen):
            try:
                moving[k].end_step()
            except SimulationDiverged as err:
                diverged[chosen[k]] = err
        if timeline is not None:
            timeline.append(("step", enter, submitted, returned, time.perf_counter()))
        return diverged

    def _begin(self, moving: Sequence[MujocoSimulator], chosen: np.ndarray, commands: np.ndarray,
               mode: CommandMode) -> None:
        """``begin_step`` of every moving copy. Wheel-speed commands on copies whose
        controller is in speed mode take the batched path: the wheel references and
        `ramp_start` computed once over [k, N, 2] (the same operations as each copy's own
        ``begin_step``, so the same bits), then each copy's ctrl written."""
        if mode not in ("unicycle", "wheels") or any(sim.voltage_gains for sim in moving) or not moving:
            for sim, command in zip(moving, commands):
                sim.begin_step(command, mode)
            return
        first, index = moving[0], self.index
        reference = wheel_references(commands, mode, first.robot_constants)
        qpos, qvel = self._gathered()
        setpoint = np.stack([sim.data.act for sim in moving])[:, index.slew_act]
        gains, _ = self._per_copy_constants()
        every = len(moving) == self.n_envs  # (then no copies of the stacked arrays are needed)
        start, clamped, beyond = ramp_start(
            reference, (qpos if every else qpos[chosen])[:, index.wheel_qpos],
            (qvel if every else qvel[chosen])[:, index.wheel_dof], setpoint, first.physics_dt,
            *(g if every else g[chosen] for g in gains))
        end, slew = ramp_end(reference, start, first.control_dt)
        for k, sim in enumerate(moving):
            sim.start_step(mode)
            sim.write_ramp(reference[k], start[k], bool(clamped[k]), beyond[k], end[k], slew[k])

    def _gathered(self) -> tuple[np.ndarray, np.ndarray]:
        """Every copy's qpos and qvel, stacked once per change of state."""
        if self._state is None:
            self._state = (np.stack([sim.data.qpos for sim in self.sims]),
                           np.stack([sim.data.qvel for sim in self.sims]))
        return self._state

    def _per_copy_constants(self):
        """The copies' controller gains (`ramp_start`'s, stacked [B, N, 2]) and monitor
        intervals (centres, inverse half-widths [B, W]); rebuilt when any copy's conditions
        object changed."""
        conditions = [sim.conditions for sim in self.sims]
        cached = self._constants
        if cached is None or any(a is not b for a, b in zip(cached[0], conditions)):
            columns = zip(*(sim.motor_constants.ramp_gains() for sim in self.sims))
            gains = [np.stack(column) for column in columns]
            intervals = [sim.monitor.watched_intervals() for sim in self.sims]
            monitor = (np.stack([row[2] for row in intervals]), np.stack([row[3] for row in intervals]))
            self._constants = cached = (conditions, gains, monitor)
        return cached[1], cached[2]

    def _suspects(self, moving: Sequence[MujocoSimulator], chosen: np.ndarray) -> np.ndarray:
        """Indices (into ``moving``) of the copies whose ``end_step`` could raise: MuJoCo
        warned, or the plausibility monitor's pre-test (`StateMonitor.check`) fires. The
        pre-test runs over all copies at once; only these copies run their ``end_step``."""
        if not moving:
            return np.zeros(0, dtype=int)
        warned = np.stack([sim.warning_counts for sim in moving]).any(axis=1)
        q_index, v_index, _, _ = moving[0].monitor.watched_intervals()
        _, (centre, inv_half) = self._per_copy_constants()
        qpos, qvel = self._gathered()
        if len(moving) < self.n_envs:
            qpos, qvel, centre, inv_half = qpos[chosen], qvel[chosen], centre[chosen], inv_half[chosen]
        return np.flatnonzero(warned | outside_intervals(qpos, qvel, q_index, v_index, centre, inv_half))

    # --- state changes; the readers are MujocoStateReaders' (contacts here) ----------
    def reset(self, env_ids, poses):
        super().reset(env_ids, poses)
        self._state = None

    def apply_conditions(self, env_id, conditions):
        super().apply_conditions(env_id, conditions)
        self._state = None  # (mj_setConst may move nothing, but the cache is cheap to rebuild)

    def robot_contacts(self):
        """[B, N]: as `MujocoSimulator.robot_contacts`, MuJoCo's contact list read only in the
        copies where two robots are close enough to touch (`robots_may_touch`)."""
        qpos = self._qpos()
        constants = self.sims[0].robot_constants
        close = robots_may_touch(qpos[:, self._pos_idx[:, :2]], qpos[:, self._quat_idx],
                                 constants.touch_reach, constants.touch_height)
        touching = np.zeros((self.n_envs, self.n_robots), dtype=bool)
        for b in np.flatnonzero(close):
            touching[b] = self.sims[b].robot_contacts()
        return touching
