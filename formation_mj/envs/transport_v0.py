"""``transport_v0``: N robots carry a box along the reference of a virtual leader (PettingZoo).

The module follows PettingZoo's conventions: `parallel_env` (the native form), `env` (AEC,
order enforced) and `raw_env` (AEC without the order wrapper); it is also registered as
``formation_mj/Transport-v0`` in PettingZoo's registry (``pettingzoo.make("parallel", …)``).
The class docstring is generated from the same specs that build the spaces and parse the
keywords, so the tables cannot drift from the code.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from formation_mj.envs.base import PettingZooEnvBase, entry_points
from formation_mj.envs.common import (
    action_change,
    arguments_table,
    draw_episode,
    drawn_energy,
    table,
)
from formation_mj.envs.transport_task import (
    ARGUMENTS,
    NAME,
    REWARD_TERMS,
    Snapshot,
    TransportTask,
    box_offsets,
    finish_observations,
    global_state,
    leader_poses,
    observation_layout,
    observe,
    read_snapshot,
    score,
    start_poses,
    state_layout,
)
from formation_mj.envs.transport_vector import TransportVectorEnv

__all__ = ["ARGUMENTS", "NAME", "REWARD_TERMS", "TransportEnv", "TransportVectorEnv", "env",
           "observation_layout", "parallel_env", "raw_env", "state_layout", "vector_env"]


class TransportEnv(PettingZooEnvBase):
    NAME = NAME
    ARGUMENTS = ARGUMENTS

    def __init__(self, **kwargs: Any):
        self._configure(kwargs)
        self.task = task = TransportTask(kwargs)
        self.params = task.params
        self.robot, self.reference, self.formation = task.robot, task.reference, task.formation
        self.sampler, self.k, self.limits = task.sampler, task.k, task.limits
        self.possible_agents = list(task.possible_agents)
        self.agents: list[str] = []
        self._set_spaces(task.observation_layout, task.state_layout)
        self.episode = self.sampler.fixed()
        self.sim = task.build_simulator()
        self.np_random = np.random.default_rng()

    # --- PettingZoo API ------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        rng = self.np_random
        self.episode = episode = draw_episode(self.sampler, self.sim, rng)
        p = self.params
        poses = start_poses(self.reference, self.formation, p["start_lag"], p["start_noise"], rng)
        self._start_episode(episode, poses, rng)
        self.agents = list(self.possible_agents)
        self.now = self._read()
        self._box_start_height = self.now.box[:, 2].copy() if self.sim.payload_pose() is not None else None
        self._slip_anchor = box_offsets(self.now)
        self._previous_actions = np.zeros((len(self.possible_agents), 2))
        self._last_observations = self._observations()
        infos = {a: {"t": 0.0, "conditions": episode} for a in self.agents}
        self._render_human()
        return self._copy(self._last_observations), infos

    def step(self, actions: Mapping[str, Any]):
        self._require_reset("step")
        if not self.agents:
            raise RuntimeError(f"{NAME}: step() after the episode ended; call reset()")
        clipped, n_clipped, lost = self._step_physics(self._action_rows(actions), "unicycle")
        sound = self.diverged is None
        if sound:
            self.now = self._read()
            self._last_observations = self._observations()
            contacts, tilts = self.sim.robot_contacts()[None], self.sim.robot_tilts()[None]
            energy = drawn_energy(self.robot.motor, self.sim.motor_voltages()[None],
                                  self.sim.wheel_speeds()[None], self.episode.physics.torque_scale,
                                  self.params["control_dt"])
        else:  # the simulator's state means nothing: the last good snapshot and observations stand in
            contacts = tilts = energy = np.zeros((1, len(self.possible_agents)))
        rate = action_change(clipped, self._previous_actions)[None]
        self._previous_actions = clipped
        outcome = score(self.now, clipped[None], self._slip_anchor, self._box_start_height,
                        np.array([sound]), contacts, tilts, self.params, energy, rate)
        self._slip_anchor = outcome.box_offset
        parts = {name: float(value[0]) for name, value in outcome.parts.items()}
        reward = float(outcome.reward[0])
        dropped, collided, flipped = (bool(outcome.dropped[0]), bool(outcome.collided[0]),
                                      bool(outcome.flipped[0]))
        terminated = dropped or collided or flipped or not sound
        truncated = (not terminated) and self.steps >= self.params["max_cycles"]
        divergence = self.divergence_info()
        error = outcome.place_error[0]
        infos = {}
        for i, agent in enumerate(self.possible_agents):
            infos[agent] = {"t": self.t, "place_error": float(error[i]), "action_clipped": int(n_clipped[i]),
                            "packet_lost": bool(lost[i]), "payload_dropped": dropped,
                            "collision": collided, "flipped": flipped, **divergence,
                            **{f"reward_{name}": value for name, value in parts.items()}}
        rewards = {a: reward for a in self.possible_agents}
        terminations = {a: terminated for a in self.possible_agents}
        truncations = {a: truncated for a in self.possible_agents}
        if terminated or truncated:
            self.agents = []
        self._render_human()
        return self._copy(self._last_observations), rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        self._require_reset("state")
        return global_state(self.now, self.state_layout)[0]

    # --- internals ---------------------------------------------------------------------
    def leader_pose(self, t: float) -> np.ndarray:
        """The virtual leader rides on the reference: (x_d(t), y_d(t), heading of ẋ_d)."""
        return leader_poses(self.reference, np.array([t]))[0]

    def _read(self) -> Snapshot:
        sim = self.sim
        pose = sim.payload_pose()
        return read_snapshot(np.array([self.t]), sim.robot_poses()[None], sim.body_velocities()[None],
                             None if pose is None else pose[None],
                             None if pose is None else np.array([sim.payload_tilt()]),
                             self.reference, self.formation)

    def _observations(self) -> dict[str, np.ndarray]:
        obs = observe(self.now, self.observation_layout, self.k)
        obs = finish_observations(obs, np.array([self.episode.sensor_noise]), [self.np_random],
                                  self.observation_layout)[0]
        return {agent: obs[i] for i, agent in enumerate(self.possible_agents)}


TransportEnv.__doc__ = f"""Five (N) differential-drive robots carry a box along a virtual leader's reference.

    The leader rides on the reference trajectory (x_d(t), y_d(t)) with the reference's
    heading; robot i's formation place is B_i(t) of the circular virtual structure, seed 000
    (15), at angle α_i = 2πi/N and radius R_f around the leader. On the ``mujoco`` backend the
    box rests on every robot's top plate; on ``kinematic`` there is no box (a virtual one
    rides on the robots' centroid) and robots are ideal unicycles.

    **Action** (per agent): Box(-1, 1, (2,), float32) = (v, ω) as fractions of the robot's
    advertised limits (Burger: 0.22 m/s, 2.84 rad/s), through the same wheel-speed loop and
    motors as scenario runs. Values outside [-1, 1] (however large) are clipped and counted in
    ``infos[agent]["action_clipped"]``. ``ValueError`` for: NaN or infinite values, anything
    but two real numbers (shape (1, 2), strings, complex numbers), an action for an agent
    that is not in the episode, a missing one. With ``action_delay`` or ``packet_loss`` the
    command passes the `CommandChannel` first.

    **Observation** (per agent, float32, own frame; clipped to the ranges; plus Gaussian noise
    of std ``sensor_noise`` when set):

{observation_layout(2).table()}

    (with ``k_neighbors`` = 2). ``state()`` gives the global state (world frame):

{state_layout(1).table()}

    (per-robot fields repeat for every robot).

    **Reward**: one team reward, the same for every agent, the sum of the parts reported as
    ``infos[agent]["reward_<part>"]``. Every step pays ``w_alive`` and its shaping costs
    (formation, payload slip, tilt, control, energy, action rate) are capped at ``w_alive``, so a
    step is never worth less than 0; a failure (drop, collision, flip, divergence) costs its weight on the
    step it happens and ends a sum that could only have grown. Carrying the box to the time
    limit is therefore the best return a policy can get. (With costs alone, ending early
    paid: the seed 000 controller scored about −54 over a full 300-step episode, a crash at
    step 25 about −20, and PPO learnt to crash.)

{table(["part", "value"], REWARD_TERMS)}

    **Episode end**: all agents *terminate* together when the box drops (its centre 5 cm below
    its start height, or tilted more than 0.5 rad), two robots touch, a robot tilts more
    than ``flip_angle``, or the physics diverged (the simulator raised `SimulationDiverged`:
    ``infos[agent]["diverged"]`` says what it detected, with ``diverged_step`` and
    ``diverged_time``; the observations and ``state()`` are those of the last good state);
    they are *truncated* after ``max_cycles`` steps (never a termination). ``infos[agent]``
    also carries ``t`` [s], ``place_error`` [m], ``packet_lost``, ``payload_dropped``,
    ``collision``, ``flipped``, ``diverged`` (None while the physics is sound); after reset,
    the episode's drawn ``conditions``. ``step()`` and ``state()`` before the first
    ``reset()`` raise ``RuntimeError``.

    **Copies**: the env pickles (also with cloudpickle, as SuperSuit's vector wrappers do)
    and deep-copies mid-episode; the copy goes on exactly as the original would (see
    `formation_mj.envs.common.FormationEnvBase`). The layouts are ``env.observation_layout``
    and ``env.state_layout`` (`formation_mj.envs.common.ObservationLayout`).

    **Arguments** (keywords; an unknown one raises ``ConfigError``):

{arguments_table(ARGUMENTS)}
    """


parallel_env, raw_env, env = entry_points(TransportEnv, __name__)


def vector_env(num_envs: int = 8, threads: int = 1, **kwargs: Any):
    """B = ``num_envs`` copies stepped together, arrays shaped ``[B, N, …]``, the physics of
    the MuJoCo copies in ``threads`` C threads (`formation_mj.envs.transport_vector.TransportVectorEnv`;
    the keywords are ``parallel_env``'s)."""
    return TransportVectorEnv(num_envs=num_envs, threads=threads, **kwargs)
