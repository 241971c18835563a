"""B MuJoCo worlds stepped together, their physics in C threads without the GIL.

Each copy is a full `MujocoSimulator` (its own model, so per-copy conditions can differ, and
its own data). A control step is, per copy, ``begin_step`` (the command checked and
written into ``ctrl``, a few microseconds of Python), one ``mujoco.mj_step(model, data,
nstep)`` call — issued from ``threads`` worker threads, each stepping a contiguous share of
the copies; MuJoCo's Python bindings release the GIL inside ``mj_step``, so the shares run
in parallel — and ``end_step`` (the divergence and plausibility checks). The readers gather
every copy's ``qpos``/``qvel`` once and compute poses, velocities and tilts with numpy
across the batch, by the same formulas as `MujocoSimulator`'s readers, so copy b equals a
single simulator stepped with the same commands bit for bit.

Why threads over ``mujoco.rollout``: rollout copies the full state in and out of its
thread-local data on every call and records the state of every physics step; here each
copy keeps its own ``MjData`` between control steps and nothing is copied
(benchmarks/env_speed.py measures both).

Only the in-physics wheel-speed loop (``Conditions.speed_loop = "physics"``, one
``mj_step`` call per control step) can be stepped this way; a batch of copies under the
discrete loop of seed 001 (3.10), which needs Python between physics steps, is a
`formation_mj.physics.batched.SimulatorBatch`.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Sequence

import mujoco
import numpy as np

from formation_mj.errors import SimulationDiverged
from formation_mj.maths import yaw_from_quat
from formation_mj.physics.batched import SimulatorBatch, check_commands
from formation_mj.physics.mujoco_backend import MujocoSimulator

# A contact between robots i and j needs their body discs to overlap once tilt is allowed
# for: a robot tilted by φ reaches up to top_plate_height·sin φ further out. Copies where no
# pair is that close skip reading MuJoCo's contact list (the usual case).
_CONTACT_MARGIN = 1e-3  # [m]


class ThreadedMujocoBatch(SimulatorBatch):
    """B `MujocoSimulator` copies whose physics runs in ``threads`` C threads.

    Args:
        simulators: the copies (same robots, control step, and the in-physics speed loop).
        threads: worker threads for the physics (1: the calling thread steps every copy).
    """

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
        self._pool = None
        # every copy has the same model structure: one set of indices serves all
        self._pos_idx, self._quat_idx = first._pos_idx, first._quat_idx
        self._linvel_idx, self._yawrate_idx = first._linvel_idx, first._yawrate_idx
        self._wheel_dof = first._wheel_dof
        self._payload_qpos = first._payload_qpos
        reach = np.array([r.body_radius for r in self.robots])
        self._pair_reach = reach[:, None] + reach[None, :] + _CONTACT_MARGIN
        self._height = np.array([r.top_plate_height for r in self.robots])
        self._upper = np.triu(np.ones((self.n_robots, self.n_robots), dtype=bool), k=1)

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
    def _step_share(self, share: Sequence[MujocoSimulator]) -> None:
        nstep = self.nstep
        for sim in share:
            mujoco.mj_step(sim.model, sim.data, nstep)

    def step(self, commands, mode="unicycle", active=None):
        commands = check_commands(commands, self.n_envs, self.n_robots)
        chosen = range(self.n_envs) if active is None else np.flatnonzero(active)
        moving = [self.sims[b] for b in chosen]
        for sim, b in zip(moving, chosen):
            sim.begin_step(commands[b], mode)
        if self.threads == 1 or len(moving) < 2:
            self._step_share(moving)
        else:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=self.threads, thread_name_prefix="mj_step")
            shares = [share for share in np.array_split(np.arange(len(moving)), self.threads) if share.size]
            list(self._pool.map(self._step_share, [[moving[k] for k in share] for share in shares]))
        diverged: list[SimulationDiverged | None] = [None] * self.n_envs
        for sim, b in zip(moving, chosen):
            sim.count_physics_steps(self.nstep)
            try:
                sim.end_step()
            except SimulationDiverged as err:
                diverged[b] = err
        return diverged

    # --- readers, across the batch ----------------------------------------------------
    def _qpos(self) -> np.ndarray:
        return np.stack([sim.data.qpos for sim in self.sims])

    def robot_poses(self):
        qpos = self._qpos()
        poses = np.empty((self.n_envs, self.n_robots, 3))
        poses[..., :2] = qpos[:, self._pos_idx[:, :2]]
        poses[..., 2] = yaw_from_quat(qpos[:, self._quat_idx])
        return poses

    def body_velocities(self):
        qpos = self._qpos()
        qvel = np.stack([sim.data.qvel for sim in self.sims])
        yaw = yaw_from_quat(qpos[:, self._quat_idx])
        lin = qvel[:, self._linvel_idx]
        out = np.empty((self.n_envs, self.n_robots, 2))
        out[..., 0] = lin[..., 0] * np.cos(yaw) + lin[..., 1] * np.sin(yaw)
        out[..., 1] = qvel[:, self._yawrate_idx]
        return out

    def wheel_speeds(self):
        return np.stack([sim.data.qvel[self._wheel_dof] for sim in self.sims])

    def robot_tilts(self):
        quat = self._qpos()[:, self._quat_idx]
        cos_tilt = 1.0 - 2.0 * (quat[..., 1] ** 2 + quat[..., 2] ** 2)
        return np.arccos(np.clip(cos_tilt, -1.0, 1.0))

    def robot_contacts(self):
        """[B, N]: as `MujocoSimulator.robot_contacts`, read only where two robots are close
        enough to touch."""
        qpos = self._qpos()
        xy = qpos[:, self._pos_idx[:, :2]]
        gap = xy[:, :, None, :] - xy[:, None, :, :]
        distance = np.sqrt(gap[..., 0] ** 2 + gap[..., 1] ** 2)
        quat = qpos[:, self._quat_idx]
        sin_tilt = 2.0 * np.sqrt(np.clip((quat[..., 1] ** 2 + quat[..., 2] ** 2)
                                         * (1.0 - quat[..., 1] ** 2 - quat[..., 2] ** 2), 0.0, None))
        lean = self._height * sin_tilt  # [B, N] how far the top reaches out
        reach = self._pair_reach + lean[:, :, None] + lean[:, None, :]
        close = ((distance < reach) & self._upper).any(axis=(1, 2))
        touching = np.zeros((self.n_envs, self.n_robots), dtype=bool)
        for b in np.flatnonzero(close):
            touching[b] = self.sims[b].robot_contacts()
        return touching

    def payload_poses(self):
        if self._payload_qpos is None:
            return None
        a = self._payload_qpos
        return np.stack([sim.data.qpos[a:a + 7] for sim in self.sims])

    def payload_tilts(self):
        pose = self.payload_poses()
        if pose is None:
            return None
        x, y = pose[:, 4], pose[:, 5]
        return np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))
