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

from formation_mj.envs.base import entry_points
from formation_mj.envs.common import arguments_table, table
from formation_mj.envs.core import TaskParallelEnv, TaskVectorEnv
from formation_mj.envs.transport_task import (
    ARGUMENTS,
    NAME,
    REWARD_TERMS,
    Snapshot,
    TransportTask,
    leader_poses,
    observation_layout,
    state_layout,
)

__all__ = ["ARGUMENTS", "NAME", "REWARD_TERMS", "TransportEnv", "TransportVectorEnv", "env",
           "observation_layout", "parallel_env", "raw_env", "state_layout", "vector_env"]


class TransportEnv(TaskParallelEnv):
    NAME = NAME
    ARGUMENTS = ARGUMENTS
    TASK = TransportTask
    task: TransportTask

    @classmethod
    def build_task(cls, params: dict[str, Any], kwargs: Mapping[str, Any]) -> TransportTask:
        return TransportTask(params, explicit=kwargs)

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        task = self.task
        self.reference, self.formation, self.k = task.reference, task.formation, task.k

    @property
    def now(self) -> Snapshot | None:
        """The `Snapshot` of the last good state (B = 1; None before the first reset)."""
        return self.task.now

    def leader_pose(self, t: float) -> np.ndarray:
        """The virtual leader rides on the reference: (x_d(t), y_d(t), heading of ẋ_d)."""
        return leader_poses(self.reference, np.array([t]))[0]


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
    that is not in the episode, a missing one. With ``command_delay`` or ``command_loss``
    (``effects``) the command passes the `CommandChannel` first.

    **Observation** (per agent, float32, own frame; clipped to the ranges; plus Gaussian noise
    of std ``sensor_noise`` when set; under ``sensor_dropout`` an agent keeps its last one):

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
    also carries ``t`` [s], ``place_error`` [m], ``command_lost``, ``payload_dropped``,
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


class TransportVectorEnv(TaskVectorEnv):
    """B copies of ``transport_v0`` (N robots carrying a box), stepped together.

    ``reset(seed=None, options=None) -> (observations, infos)`` and
    ``step(actions) -> (observations, rewards, terminations, truncations, infos)``, where

    ===============  ================  ==========================================================
    name             shape, dtype      meaning
    ===============  ================  ==========================================================
    actions          [B, N, 2]         each robot's (v, ω) as fractions of its limits (as in
                                       ``parallel_env``); clipped to [-1, 1]; NaN/inf or another
                                       shape raise ``ValueError``
    observations     [B, N, obs], f32  robot i of copy b, ``parallel_env``'s observation layout
    rewards          [B, N], f64       the team reward of the copy, for each of its robots
    terminations     [B, N], bool      box dropped, robots touching, a robot flipped, physics
                                       diverged (all robots of a copy together)
    truncations      [B, N], bool      ``max_cycles`` reached (never a termination)
    ===============  ================  ==========================================================

    **Auto-reset, same step**: a copy whose episode ended is reset inside ``step``; the
    observations returned for it are the first of its next episode, and
    ``infos["final_observation"]`` [B, N, obs] holds the last ones of the episode that ended,
    for the copies where ``infos["_final_observation"]`` [B] is True (Gymnasium's
    ``AutoresetMode.SAME_STEP`` convention; what stable-baselines3 needs for bootstrapping a
    truncated episode). A reset copy draws its next episode's conditions and start from its
    own generator, as ``parallel_env.reset()`` without a seed would.

    **infos** (dict of arrays, copy first): ``t`` [B] [s] (of the step, before any reset),
    ``place_error`` [B, N] [m], ``action_clipped`` [B, N], ``command_lost`` [B, N],
    ``payload_dropped``, ``collision``, ``flipped`` [B] bool, ``diverged`` [B] (object: None
    or what the simulator detected) with ``diverged_step`` [B] (-1 where none) and
    ``diverged_time`` [B] (NaN where none), ``reward_<part>`` [B] for every part of
    ``REWARD_TERMS``, ``final_observation``/``_final_observation`` as above (and, in a step
    where an episode ended, ``final_state`` [B, state]: ``state()`` before the reset), and
    ``conditions``: the B copies' current `EpisodeConditions` (after any reset).

    **Seeds**: ``reset(seed=s)`` seeds copy b with ``s + b``; a list of B seeds seeds each
    copy; ``seed=None`` leaves the generators as they are (fresh entropy on the first reset).

    Args:
        num_envs: B, the number of copies (1-8192, `formation_mj.envs.core.MAX_COPIES`).
        threads: threads stepping the MuJoCo copies' physics (1-64; ignored by the kinematic
            backend and the discrete wheel-speed loop).
        device: the Warp device of ``backend="warp"`` ("cpu", "cuda", "cuda:0", …; None:
            Warp's default, its first GPU where there is one).
        **kwargs: the keywords of ``transport_v0.parallel_env``; ``backend`` may also be
            ``"warp"`` here: the MuJoCo copies stepped as one MuJoCo Warp model (float32, so
            a copy matches ``"mujoco"`` to a tolerance, not bit for bit; docs/scaling.md and
            `formation_mj.physics.batched_warp`).
    """

    SINGLE = TransportEnv
    task: TransportTask


parallel_env, raw_env, env = entry_points(TransportEnv, __name__)


def vector_env(num_envs: int = 8, threads: int = 1, device: str | None = None, **kwargs: Any):
    """B = ``num_envs`` copies stepped together, arrays shaped ``[B, N, …]``, the physics of
    the MuJoCo copies in ``threads`` C threads, or with ``backend="warp"`` as one MuJoCo Warp
    model on ``device`` (`TransportVectorEnv`; the keywords are ``parallel_env``'s)."""
    return TransportVectorEnv(num_envs=num_envs, threads=threads, device=device, **kwargs)
