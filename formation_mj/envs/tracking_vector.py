"""``formation_mj/Tracking-v0`` as a Gymnasium vector env: B copies of the task stepped together.

``gymnasium.make_vec("formation_mj/Tracking-v0", num_envs=B, vectorization_mode="vector_entry_point",
**kwargs)`` builds a `TrackingVectorEnv`. Observations, rewards, terminations and resets are
computed with numpy over the copies by the same functions `TrackingEnv` calls with one copy
(`formation_mj.envs.tracking.tracking_state` and its neighbours), and the physics runs through a
`formation_mj.physics.batched.BatchedSimulator`, so copy b is bit for bit the single env
(see the class docstring).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from formation_mj.control.trajectories import make_reference
from formation_mj.envs import TRACKING_MAX_EPISODE_STEPS, tracking
from formation_mj.envs.common import (
    ENV_CONDITIONS,
    Argument,
    BatchedCommandChannel,
    action_change,
    arguments_table,
    check_finite,
    clip_unit,
    drawn_energy,
    integer_in,
    parse_arguments,
)
from formation_mj.envs.presets import ConditionSampler
from formation_mj.errors import ConfigError
from formation_mj.physics import make_simulator
from formation_mj.physics.batched import BatchedSimulator, SimulatorBatch
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.robots import get_robot
from formation_mj.physics.world import RobotPlacement

NAME = tracking.NAME
MAX_EPISODE_STEPS = TRACKING_MAX_EPISODE_STEPS  # the registered TimeLimit


def _check_max_episode_steps(field: str, value: Any) -> int:
    # gymnasium.make treats None as "the registered limit"; so does the vector env.
    return MAX_EPISODE_STEPS if value is None else integer_in(1, 10 ** 9)(field, value)


def _check_autoreset_mode(field: str, value: Any) -> AutoresetMode:
    if isinstance(value, AutoresetMode):
        return value
    for mode in AutoresetMode:
        if value in (mode.value, mode.name, mode.name.lower()):
            return mode
    raise ConfigError(field, f"unknown autoreset mode {value!r}; allowed: "
                             f"{', '.join(repr(m.value) for m in AutoresetMode)} (or AutoresetMode members)")


def _check_render_mode(field: str, value: Any) -> None:
    if value is not None:
        raise ConfigError(field, f"the vector env does not render (got {value!r}); render a single "
                                 "gymnasium.make('formation_mj/Tracking-v0') instead")
    return None


# The single env's keywords (same checks, same defaults), then the vector env's own.
VECTOR_ARGUMENTS = [
    *[Argument(a.name, a.default, a.doc + " (None only: the vector env does not render)", _check_render_mode)
      if a.name == "render_mode" else a for a in tracking.ARGUMENTS],
    Argument("num_envs", 1, "B, the number of copies (≥ 1)", integer_in(1, 1_000_000)),
    Argument("max_episode_steps", MAX_EPISODE_STEPS, "truncation after this many steps of an episode "
             "(make_vec passes the registered 400); None: 400", _check_max_episode_steps),
    Argument("autoreset_mode", AutoresetMode.NEXT_STEP.value, "'NextStep' (default), 'SameStep' or "
             "'Disabled' (gymnasium.vector.AutoresetMode)", _check_autoreset_mode),
    Argument("threads", 1, "worker threads of the physics batch (used by batches that have them)",
             integer_in(1, 1024)),
]


def _make_batch(backend: str, placements: Sequence[RobotPlacement], control_dt: float,
                conditions_list: Sequence[Conditions], threads: int) -> BatchedSimulator:
    """The physics of the copies: one copy per entry of ``conditions_list`` (its starting
    conditions), each built as `TrackingEnv` builds its simulator. ``kinematic`` runs on the
    numpy `BatchedKinematicSimulator` (bit-identical to one `KinematicSimulator` per copy);
    ``mujoco`` on a `ThreadedMujocoBatch` (physics in ``threads`` C threads) under the
    in-physics wheel-speed loop, on a `SimulatorBatch` (one copy after another) under the
    discrete one."""
    if backend == "kinematic":
        from formation_mj.physics.batched_kinematic import BatchedKinematicSimulator

        return BatchedKinematicSimulator(placements, control_dt, len(conditions_list),
                                         conditions=list(conditions_list))
    sims = [make_simulator(backend, placements, control_dt, c) for c in conditions_list]
    if all(sim.single_call for sim in sims):
        from formation_mj.physics.batched_mujoco import ThreadedMujocoBatch

        return ThreadedMujocoBatch(sims, threads=threads)
    return SimulatorBatch(sims)


def _put(infos: dict, key: str, values: Any, mask: np.ndarray) -> None:
    """``infos[key]`` and its mask ``infos["_" + key]`` as `SyncVectorEnv` would build them
    from the single envs' infos (entries outside ``mask`` are 0, False or None); nothing
    when no copy has the key."""
    if not mask.any():
        return
    values = np.asarray(values)
    if values.dtype == object:
        array = np.full(len(mask), None, dtype=object)
        array[mask] = values[mask]
    else:
        array = np.where(mask, values, np.zeros((), values.dtype))
    infos[key], infos[f"_{key}"] = array, mask.copy()


class TrackingVectorEnv(VectorEnv):
    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, **kwargs: Any):
        p = self.params = parse_arguments(VECTOR_ARGUMENTS, {"num_envs": num_envs, **kwargs}, NAME)
        self.num_envs = n = p["num_envs"]
        self.max_episode_steps = p["max_episode_steps"]
        self.autoreset_mode = p["autoreset_mode"]
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = None
        self.robot = get_robot(p["robot"])
        self.reference = make_reference(p["reference"], field=f"{NAME}.reference")
        try:
            self.sampler = ConditionSampler(p["preset"], p["conditions"], p["randomize"], base=ENV_CONDITIONS)
        except ConfigError as err:
            raise ConfigError(f"{NAME}.{err.field}", err.message) from None
        if p["action_mode"] == "unicycle":
            self.limits = np.array([self.robot.v_max, self.robot.omega_max])
        else:
            self.limits = np.full(2, self.robot.wheel_speed_limit)
        self.single_observation_space = tracking.OBSERVATION.space()
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_layout = tracking.OBSERVATION

        fixed = self.sampler.fixed()
        self.episodes = [fixed] * n
        x, y = self.reference.position(0.0)
        start = RobotPlacement(self.robot, float(x), float(y), float(self.reference.heading(0.0)))
        self.batch = _make_batch(p["backend"], [start], p["control_dt"], [fixed.physics] * n, p["threads"])
        self.channel = BatchedCommandChannel(n, 1)
        self.np_randoms: list[np.random.Generator | None] = [None] * n  # one generator per copy
        self.steps = np.zeros(n, dtype=np.int64)
        self.t = np.zeros(n)
        self._noise = np.zeros(n)
        self._last_obs = np.zeros((n, tracking.OBSERVATION.size), dtype=np.float32)
        self._last_distance = np.zeros(n)
        self._last_heading = np.zeros(n)
        self._done = np.zeros(n, dtype=bool)  # ended last step: reset at the next (NextStep)
        self._previous_actions = np.zeros((n, 2))
        self._started = False

    # --- reset -------------------------------------------------------------------------
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + b for b in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"{NAME}: seeds passed as a list must number num_envs={n}, got {len(seeds)}")
        mask = np.ones(n, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not (isinstance(mask, np.ndarray) and mask.shape == (n,) and mask.dtype == np.bool_):
                raise ValueError(f"{NAME}: options['reset_mask'] must be a bool array of shape ({n},), "
                                 f"got {mask!r}")
            if not mask.any():
                raise ValueError(f"{NAME}: options['reset_mask'] resets no copy")
        elif not self._started:
            self._started = True
        if not self._started:
            raise RuntimeError(f"{NAME}: reset with a reset_mask before a full reset(); call reset() first")
        ids = np.flatnonzero(mask)
        for b in ids:
            if seeds[b] is not None:
                self.np_randoms[b], _ = seeding.np_random(seeds[b])
        self._begin(ids)
        self._done[ids] = False
        observations = self._last_obs.copy()
        infos: dict[str, Any] = {}
        self._reset_infos(infos, mask)
        return observations, infos

    def _begin(self, ids: np.ndarray) -> None:
        """Copies ``ids`` start an episode: conditions and start drawn from their own
        generators as `TrackingEnv.reset` draws them, physics and channel reset, observed."""
        poses = np.empty((len(ids), 1, 3))
        for k, b in enumerate(ids):
            if self.np_randoms[b] is None:  # as gymnasium.Env.np_random: seeded from entropy
                self.np_randoms[b], _ = seeding.np_random()
            rng = self.np_randoms[b]
            self.episodes[b] = episode = self.sampler.sample(rng)  # draw_episode, per copy
            if episode.physics != self.batch.conditions(b):
                self.batch.apply_conditions(b, episode.physics)
            poses[k, 0] = tracking.start_pose(self.reference, self.params["start_noise"], rng)
            self.channel.reset(b, episode.action_delay, episode.packet_loss, rng)
            self._noise[b] = episode.sensor_noise
        self.batch.reset(ids, poses)
        self.steps[ids] = 0
        self.t[ids] = 0.0
        self._previous_actions[ids] = 0.0
        self._observe(ids)

    def _observe(self, ids: np.ndarray) -> None:
        """The observations, distances and heading errors of copies ``ids`` now (into the
        last-good-state arrays); sensor noise from each copy's generator."""
        if len(ids) == 0:
            return
        raw, distance, heading_error = tracking.tracking_state(
            self.reference, self.t[ids], self.batch.robot_poses()[ids, 0],
            self.batch.body_velocities()[ids, 0], self.batch.wheel_speeds()[ids, 0])
        rngs = [self.np_randoms[b] for b in ids]
        self._last_obs[ids] = tracking.noisy_observations(raw, self._noise[ids], rngs)
        self._last_distance[ids] = distance
        self._last_heading[ids] = heading_error

    def _reset_infos(self, infos: dict, mask: np.ndarray) -> None:
        conditions = np.full(self.num_envs, None, dtype=object)
        for b in np.flatnonzero(mask):
            conditions[b] = self.episodes[b]
        _put(infos, "t", self.t, mask)
        _put(infos, "conditions", conditions, mask)

    # --- step --------------------------------------------------------------------------
    def step(self, actions):
        n, p = self.num_envs, self.params
        if not self._started:
            raise RuntimeError(f"{NAME}: step() before reset(); call reset() first")
        actions = np.asarray(actions)
        if actions.dtype.kind not in "iuf":
            raise ValueError(f"{NAME}: actions must be real numbers (int or float), "
                             f"got {actions.dtype} values")
        if actions.shape != (n, 2):
            raise ValueError(f"{NAME}: actions must have shape (num_envs, 2) = ({n}, 2), got {actions.shape}")
        actions = actions.astype(float)
        if not np.isfinite(actions).all():
            bad = np.flatnonzero(~np.isfinite(actions).all(axis=1)).tolist()
            check_finite(actions[bad], f"{NAME}: copies {bad}")  # raises, naming the copies
        if self.autoreset_mode == AutoresetMode.DISABLED and self._done.any():
            raise RuntimeError(f"{NAME}: copies {np.flatnonzero(self._done).tolist()} ended; reset them "
                               "(reset(options={'reset_mask': ...})) before stepping "
                               "(autoreset_mode Disabled)")
        resetting = self._done.copy() if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(n, bool)
        stepping = ~resetting
        if resetting.any():  # NextStep: these copies' actions are ignored
            self._begin(np.flatnonzero(resetting))

        clipped, n_clipped = clip_unit(actions)
        executed, lost = self.channel.send((clipped * self.limits)[:, None, :], stepping)
        errors = self.batch.step(executed, p["action_mode"], active=stepping)
        diverged = np.array([e is not None for e in errors]) & stepping
        self.steps[stepping] += 1
        self.t = self.steps * p["control_dt"]
        good = stepping & ~diverged
        self._observe(np.flatnonzero(good))  # a diverged copy keeps its last good state
        observations = self._last_obs.copy()
        distance, heading_error = self._last_distance.copy(), self._last_heading.copy()
        flipped = good & (self.batch.robot_tilts()[:, 0] > p["flip_angle"])

        torque_scale = np.array([episode.physics.torque_scale for episode in self.episodes])
        energy = drawn_energy(self.robot.motor, self.batch.motor_voltages(), self.batch.wheel_speeds(),
                              torque_scale, p["control_dt"])[:, 0]
        energy[~good] = 0.0
        rate = action_change(clipped, self._previous_actions)
        self._previous_actions = np.where(stepping[:, None], clipped, self._previous_actions)
        parts, rewards = tracking.reward_parts(p, distance, heading_error, clipped, diverged, energy, rate)
        rewards = np.where(stepping, rewards, 0.0)
        terminated = tracking.is_terminated(p, distance, flipped, diverged) & stepping
        truncated = stepping & (self.steps >= self.max_episode_steps)  # the TimeLimit's rule

        reasons = np.full(n, None, dtype=object)
        steps_at, times_at = np.zeros(n, dtype=np.int64), np.zeros(n)
        for b in np.flatnonzero(diverged):
            reasons[b], steps_at[b], times_at[b] = errors[b].reason, errors[b].step, errors[b].time
        step_info = {"t": self.t, "distance": distance, "heading_error": heading_error,
                     "action_clipped": n_clipped, "packet_lost": lost[:, 0], "flipped": flipped,
                     "diverged": reasons, **{f"reward_{k}": v for k, v in parts.items()}}

        infos: dict[str, Any] = {}
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            final_obs = np.full(n, None, dtype=object)
            for b in np.flatnonzero(done):
                final_obs[b] = observations[b].copy()
            final_info: dict[str, Any] = {}
            self._step_infos(final_info, step_info, done, diverged, steps_at, times_at)
            _put(infos, "final_obs", final_obs, done)
            infos["final_info"], infos["_final_info"] = final_info, done.copy()
            self._begin(np.flatnonzero(done))
            observations[done] = self._last_obs[done]
            reported = stepping & ~done  # the others report their reset instead
            self._step_infos(infos, {**step_info, "t": self.t}, reported, diverged, steps_at, times_at)
            self._reset_infos(infos, done)
            infos["t"], infos["_t"] = self.t.copy(), np.ones(n, dtype=bool)
        else:
            self._step_infos(infos, step_info, stepping, diverged, steps_at, times_at)
            self._reset_infos(infos, resetting)
            if resetting.any():
                infos["t"], infos["_t"] = self.t.copy(), np.ones(n, dtype=bool)
            self._done = done
        return observations, rewards, terminated, truncated, infos

    @staticmethod
    def _step_infos(infos, step_info, mask, diverged, steps_at, times_at) -> None:
        for key, values in step_info.items():
            _put(infos, key, values, mask)
        _put(infos, "diverged_step", steps_at, diverged & mask)
        _put(infos, "diverged_time", times_at, diverged & mask)

    def close_extras(self, **kwargs: Any) -> None:
        self.batch.close()


TrackingVectorEnv.__doc__ = f"""B copies of ``formation_mj/Tracking-v0`` stepped together \
(a Gymnasium `VectorEnv`).

    ``gymnasium.make_vec("formation_mj/Tracking-v0", num_envs=B, vectorization_mode="vector_entry_point",
    **kwargs)`` (or ``TrackingVectorEnv(num_envs=B, **kwargs)``) takes the keywords of
    `formation_mj.envs.tracking.TrackingEnv` (same defaults, checks and presets), plus
    ``num_envs``, ``max_episode_steps``, ``autoreset_mode`` and ``threads``. Each copy has one robot.

    **Spaces**: ``single_action_space`` Box(-1, 1, (2,), float32) and ``single_observation_space``
    (the 9 elements of TrackingEnv's table, float32); ``action_space`` and ``observation_space``
    are their batches, (B, 2) and (B, 9).

    **Returns**: ``reset()`` → (observations [B, 9] float32, infos); ``step(actions [B, 2])`` →
    (observations [B, 9] float32, rewards [B] float64, terminations [B] bool, truncations [B]
    bool, infos). Actions of another shape, of a non-real dtype, or with NaN or infinite values
    raise ``ValueError`` naming the problem (and the copies); finite values outside [-1, 1] are
    clipped and counted as in the single env.

    **Same as the single env, bit for bit**: copy b of ``reset(seed=s)`` is ``gymnasium.make(
    "formation_mj/Tracking-v0", **kwargs).reset(seed=s + b)`` (Gymnasium's vector seeding, as
    ``SyncVectorEnv.reset``: an int s seeds copy b with s + b, a list gives one seed or None per
    copy, None leaves each copy's generator going, or seeds it from entropy the first time), and
    its steps return exactly (==) what that env's steps return for copy b's actions, including
    the per-episode condition draws, start offsets, sensor noise, command delay and packet
    loss, each from copy b's own generator (``np_randoms[b]``). Observations, distances,
    rewards and terminations are computed over the batch by the functions TrackingEnv calls
    with one copy; the physics runs on a `formation_mj.physics.batched.BatchedSimulator`.

    **Episode end**: *terminated* as the single env (farther than ``max_distance``, flipped, or
    the physics diverged: that copy alone ends, ``infos["diverged"]`` saying why, with
    ``diverged_step`` and ``diverged_time``, the observation its last good one; the others go
    on); *truncated* after ``max_episode_steps`` steps (``make_vec`` passes the registered
    400), never terminated for time.

    **Autoreset** (``metadata["autoreset_mode"]``): ``NextStep`` by default, Gymnasium's own
    default and what ``SyncVectorEnv`` and the Gymnasium vector wrappers (observation
    wrappers refuse ``SameStep``) expect: the step after a copy ended resets that copy
    (without a seed: its generator goes on), ignores its action and returns its first
    observation with reward 0 and neither flag. ``autoreset_mode="SameStep"`` (what SB3-style
    loops want) resets in the ending step and puts the last observation and info in
    ``infos["final_obs"]`` and ``infos["final_info"]``; ``"Disabled"`` leaves resets to
    ``reset(options={{"reset_mask": mask}})``.

    **Infos** follow Gymnasium's vector convention, exactly as ``SyncVectorEnv`` builds them
    from the single envs' infos: a dict of arrays [B] with a bool mask ``infos["_<key>"]`` of the
    copies that have the key (entries outside it are 0, False or None). Stepped copies have
    ``t``, ``distance``, ``heading_error``, ``action_clipped``, ``packet_lost``, ``flipped``,
    ``diverged`` (None while sound; an object array), ``reward_<part>`` (position, heading,
    control, diverged) and, for copies that diverged, ``diverged_step`` and ``diverged_time``;
    copies that were reset have ``t`` (0) and ``conditions`` (their `EpisodeConditions`).

    **Not here**: rendering (``render_mode`` must be None) and pickling.

    **Arguments** (keywords; an unknown one raises ``ConfigError``):

{arguments_table(VECTOR_ARGUMENTS)}
    """
