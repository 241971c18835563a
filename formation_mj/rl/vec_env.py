"""A parameter-sharing adapter from a PettingZoo ``ParallelEnv`` to a stable-baselines3 ``VecEnv``.

`ParallelVecEnv`: every agent of every copy of the environment is one slot of the vector,
so ``num_envs = n_copies × n_agents`` and one policy acts for all robots. Copies run in the
main process (``n_workers=0``) or are split over worker processes (``n_workers=W``; each
worker steps its share of the copies, like SB3's ``SubprocVecEnv`` but several multi-agent
copies per process).

Truncation reaches SB3 as truncation
------------------------------------
SB3's on-policy rollout adds ``gamma * V(terminal_observation)`` to the last reward of an
episode **only** when the step's info has ``TimeLimit.truncated = True`` and a
``terminal_observation``: a time limit is not a property of the task, so the value of the
state the robot was in when the clock ran out must be bootstrapped; a termination (payload
dropped, collision, flip) is a real end with value 0.

The PettingZoo tutorial path, SuperSuit, and its caveats
-------------------------------------------------------
SuperSuit 3.11 works on transport_v0 (``pip install supersuit``; the env pickles, and
``concat_vec_envs_v1`` cloudpickles it once per copy, into worker processes with
``num_cpus > 1``)::

    import supersuit as ss
    venv = ss.pettingzoo_env_to_vec_env_v1(transport_v0.parallel_env(max_cycles=300))
    venv = ss.concat_vec_envs_v1(venv, 4, num_cpus=0, base_class="stable_baselines3")
    venv.venv.reset(seed=0)          # copy j gets seed 0 + j (see the second caveat)
    model = PPO("MlpPolicy", venv).learn(100_000)

(tests/test_supersuit.py trains it and checks that worker processes step as the
in-process copies do). Two caveats make this adapter the project's path:

* **Truncation arrives as termination.** SuperSuit's SB3 wrapper returns
  ``dones = terminations | truncations`` and never writes ``TimeLimit.truncated``: every
  ``max_cycles`` time-out reaches PPO as a termination, the value target of the last states
  of every episode is wrong (0 instead of the bootstrapped value), and the policy learns
  that the world ends at step ``max_cycles``. Correcting it from outside would need a
  wrapper between SuperSuit's two layers that re-derives the flag from the per-agent
  truncations it has already merged; this adapter (one step loop shared by the in-process
  and the worker path) reports it right.
* **No seeding through SB3.** Its vector has no ``seed()``, so ``PPO(…, seed=s)`` raises
  ``AttributeError``; seed the copies with ``venv.venv.reset(seed=s)`` before training.
  Unseeded, every copy is a clone of the one env that was pickled, generator included,
  and all copies start every episode alike.

So, in this adapter, when a copy's episode ends every slot of that copy reports
``done = True`` with

* ``info["terminal_observation"]`` — the agent's last observation (the one returned with
  the final step; the slot's observation in the returned batch is already the first one of
  the next episode),
* ``info["TimeLimit.truncated"] = truncated and not terminated`` (the same rule as SB3's own
  ``DummyVecEnv``),

and the copy is reset at once (auto-reset). The per-agent infos of the environment are
passed through. A physics divergence is such an end: the environment terminates the
episode with ``info["diverged"]`` set (`formation_mj.envs.common.FormationEnvBase`), and
training goes on with the copy reset.

Episode ends that are not simultaneous
--------------------------------------
The slots of a copy are fixed, so a copy's episode ends for all its agents together: the
testbed's environments end every agent at once (team termination, common step limit). If
an environment ends only some agents, the copy's episode is cut for the others at that
step: they are reported as truncated (``TimeLimit.truncated = True``, their value is
bootstrapped, as for any episode cut from outside) with ``info["episode_cut"] = True``.

Seeds
-----
``venv.seed(s)`` (PPO calls it with its ``seed``) makes the next ``reset()`` reset copy
``j`` with seed ``s + j`` — the same rule as SB3's vector envs, counted in copies rather than
slots. Auto-resets after an episode end use no seed (each copy's generator continues), so a
run is reproducible from ``s`` alone, and the same copies give the same numbers whether
they run in the main process or in workers.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper


# --- the adapter ---------------------------------------------------------------------------
class _Copies:
    """A group of ParallelEnv copies stepped in one process; slot ``k * n_agents + i`` is agent
    ``i`` of local copy ``k``. Used as is in the main process and inside each worker, so both
    paths run the same code."""

    def __init__(self, envs: Sequence[Any]):
        if not envs:
            raise ValueError("a group needs at least one environment copy")
        self.envs = list(envs)
        first = self.envs[0]
        self.agents = list(first.possible_agents)
        self.observation_space = first.observation_space(self.agents[0])
        self.action_space = first.action_space(self.agents[0])
        for env in self.envs:
            if list(env.possible_agents) != self.agents:
                raise ValueError("all copies must have the same possible_agents")
            for agent in self.agents:
                if env.observation_space(agent) != self.observation_space or \
                        env.action_space(agent) != self.action_space:
                    raise ValueError(
                        f"parameter sharing needs one observation and one action space for all "
                        f"agents; {agent} differs from {self.agents[0]}")
        n = len(self.envs) * len(self.agents)
        self._obs = np.zeros((n, *self.observation_space.shape), dtype=self.observation_space.dtype)

    def spaces(self):
        return self.agents, self.observation_space, self.action_space

    def _put(self, k: int, obs: Mapping[str, Any]) -> None:
        base = k * len(self.agents)
        for i, agent in enumerate(self.agents):
            if agent in obs:
                self._obs[base + i] = obs[agent]
            else:
                self._obs[base + i] = 0

    def _reset_copy(self, k: int, seed: int | None, options: dict | None):
        env = self.envs[k]
        obs, infos = env.reset(seed=seed, options=options or None)
        if list(env.agents) != self.agents:
            raise RuntimeError(f"after reset the copy has agents {env.agents}, "
                               f"expected all of {self.agents}")
        self._put(k, obs)
        return [dict(infos.get(agent, {})) for agent in self.agents]

    def reset(self, seeds: Sequence[int | None], options: Sequence[dict | None]):
        infos = []
        for k in range(len(self.envs)):
            infos.extend(self._reset_copy(k, seeds[k], options[k]))
        return self._obs.copy(), infos

    def step(self, actions: np.ndarray):
        n_agents = len(self.agents)
        rewards = np.zeros(len(self._obs), dtype=np.float32)
        dones = np.zeros(len(self._obs), dtype=bool)
        infos: list[dict] = []
        reset_infos: list[dict] = []
        for k, env in enumerate(self.envs):
            base = k * n_agents
            live = set(env.agents)
            act = {agent: actions[base + i] for i, agent in enumerate(self.agents) if agent in live}
            obs, rew, term, trunc, info = env.step(act)
            ended = any(term.get(a, False) or trunc.get(a, False) for a in self.agents)
            over = ended or not env.agents
            copy_infos = []
            for i, agent in enumerate(self.agents):
                slot = base + i
                rewards[slot] = rew.get(agent, 0.0)
                item = dict(info.get(agent, {}))
                terminated = bool(term.get(agent, False))
                truncated = bool(trunc.get(agent, False))
                if over and not (terminated or truncated):
                    truncated = True
                    item["episode_cut"] = True
                item["TimeLimit.truncated"] = truncated and not terminated
                if over:
                    dones[slot] = True
                    last = obs.get(agent)
                    item["terminal_observation"] = (
                        np.asarray(last, dtype=self._obs.dtype).copy() if last is not None
                        else self._obs[slot].copy())
                copy_infos.append(item)
            infos.extend(copy_infos)
            if over:
                reset_infos.extend(self._reset_copy(k, None, None))
            else:
                self._put(k, obs)
                reset_infos.extend({} for _ in self.agents)
        return self._obs.copy(), rewards, dones, infos, reset_infos

    def get_attr(self, name: str, copies: Sequence[int]):
        return [getattr(self.envs[k], name) for k in copies]

    def set_attr(self, name: str, value: Any, copies: Sequence[int]):
        for k in copies:
            setattr(self.envs[k], name, value)

    def env_method(self, name: str, args, kwargs, copies: Sequence[int]):
        return [getattr(self.envs[k], name)(*args, **kwargs) for k in copies]

    def close(self):
        for env in self.envs:
            env.close()


def _worker(remote, parent_remote, fns_wrapper) -> None:
    """Worker-process loop: build its copies, then answer (command, data) messages with
    ("ok", result) or ("error", traceback text). It ends with its parent (the forkserver,
    which ends with the training process), even one killed outright."""
    from formation_mj.processes import die_with_parent

    die_with_parent()
    parent_remote.close()
    try:
        group = _Copies([fn() for fn in fns_wrapper.var])
        remote.send(("ok", group.spaces()))
    except Exception:  # noqa: BLE001 — forwarded to the parent
        remote.send(("error", traceback.format_exc()))
        remote.close()
        return
    while True:
        try:
            cmd, data = remote.recv()
        except (EOFError, KeyboardInterrupt):
            break
        if cmd == "close":
            group.close()
            remote.send(("ok", None))
            remote.close()
            break
        try:
            result = getattr(group, cmd)(*data)
            remote.send(("ok", result))
        except AttributeError as err:  # get_attr of a missing attribute: SB3 expects this type
            remote.send(("attribute_error", str(err)))
        except Exception:  # noqa: BLE001 — forwarded to the parent
            remote.send(("error", traceback.format_exc()))


def _answer(remote):
    status, result = remote.recv()
    if status == "attribute_error":
        raise AttributeError(result)
    if status == "error":
        raise RuntimeError(f"environment worker failed:\n{result}")
    return result


class ParallelVecEnv(VecEnv):
    """PettingZoo ParallelEnv copies as one SB3 VecEnv, one slot per agent of each copy.

    Args:
        env_fns: one callable per copy, each returning a new ParallelEnv (picklable,
            e.g. a ``functools.partial`` of a module-level function, when
            ``n_workers > 0``).
        n_workers: 0 steps every copy in this process; ``W ≥ 1`` splits the copies into
            ``W`` contiguous groups, one worker process each.
        start_method: multiprocessing start method for the workers (default
            ``forkserver`` where available, else ``spawn`` — as SB3's SubprocVecEnv).

    Slot ``j * n_agents + i`` is agent ``possible_agents[i]`` of copy ``j``. See the module
    docstring for the episode-end, truncation and seeding rules.
    """

    def __init__(self, env_fns: Sequence[Callable[[], Any]], n_workers: int = 0,
                 start_method: str | None = None):
        env_fns = list(env_fns)
        if not env_fns:
            raise ValueError("ParallelVecEnv needs at least one environment copy")
        if not 0 <= n_workers <= len(env_fns):
            raise ValueError(f"n_workers = {n_workers} must be in [0, {len(env_fns)}] "
                             f"(the number of copies)")
        self.n_copies = len(env_fns)
        self.n_workers = n_workers
        self.waiting = False
        self.closed = False
        self._local: _Copies | None = None
        self._remotes: list = []
        self._processes: list = []
        if n_workers == 0:
            self._local = _Copies([fn() for fn in env_fns])
            self._groups = [list(range(self.n_copies))]
            agents, obs_space, act_space = self._local.spaces()
        else:
            if start_method is None:
                start_method = ("forkserver" if "forkserver" in mp.get_all_start_methods()
                                else "spawn")
            ctx = mp.get_context(start_method)
            self._groups = [list(map(int, g)) for g in
                            np.array_split(np.arange(self.n_copies), n_workers)]
            for group in self._groups:
                remote, work_remote = ctx.Pipe()
                fns = CloudpickleWrapper([env_fns[j] for j in group])
                # every context has Process; typeshed types get_context(str) as BaseContext,
                # which declares none (only its fork/spawn/forkserver subclasses do)
                proc = ctx.Process(  # type: ignore[attr-defined]
                    target=_worker, args=(work_remote, remote, fns), daemon=True)
                proc.start()
                work_remote.close()
                self._remotes.append(remote)
                self._processes.append(proc)
            answers = []
            for remote in self._remotes:
                try:
                    answers.append(_answer(remote))
                except Exception:
                    self.close()
                    raise
            agents, obs_space, act_space = answers[0]
        self.agents = list(agents)
        self.n_agents = len(self.agents)
        # copy j -> (group index, index inside the group)
        self._where = {j: (g, k) for g, group in enumerate(self._groups)
                       for k, j in enumerate(group)}
        super().__init__(self.n_copies * self.n_agents, obs_space, act_space)

    # -- helpers --
    def _call(self, cmd: str, per_group_args: Sequence[tuple]) -> list:
        if self._local is not None:
            return [getattr(self._local, cmd)(*per_group_args[0])]
        for remote, args in zip(self._remotes, per_group_args):
            remote.send((cmd, args))
        return [_answer(remote) for remote in self._remotes]

    def _copy_of_slots(self, indices) -> list[int]:
        return [i // self.n_agents for i in self._get_indices(indices)]

    def _per_copy(self, cmd: str, copies: list[int], *args) -> list:
        """Run a per-copy command on the given copies, in the order given."""
        unique = sorted(set(copies))
        results: dict[int, Any] = {}
        for g, _group in enumerate(self._groups):
            local = [self._where[j][1] for j in unique if self._where[j][0] == g]
            if not local:
                continue
            if self._local is not None:
                out = getattr(self._local, cmd)(*args, local)
            else:
                self._remotes[g].send((cmd, (*args, local)))
                out = _answer(self._remotes[g])
            for k, value in zip(local, out):
                results[self._groups[g][k]] = value
        return [results[j] for j in copies]

    # -- VecEnv API --
    def seed(self, seed: int | None = None) -> list[int | None]:
        """Copy ``j`` is reset with ``seed + j`` at the next ``reset()``; returns the seed
        of each slot (its copy's)."""
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._seeds = [seed + j for j in range(self.n_copies) for _ in range(self.n_agents)]
        return list(self._seeds)

    def reset(self):
        seeds = [self._seeds[j * self.n_agents] for j in range(self.n_copies)]
        options = [self._options[j * self.n_agents] or None for j in range(self.n_copies)]
        answers = self._call("reset", [([seeds[j] for j in g], [options[j] for j in g])
                                       for g in self._groups])
        obs = np.concatenate([a[0] for a in answers])
        self.reset_infos = [info for a in answers for info in a[1]]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        if self._local is not None:
            self._actions = actions
        else:
            for remote, group in zip(self._remotes, self._groups):
                lo, hi = group[0] * self.n_agents, (group[-1] + 1) * self.n_agents
                remote.send(("step", (actions[lo:hi],)))
        self.waiting = True

    def step_wait(self):
        if self._local is not None:
            answers = [self._local.step(self._actions)]
        else:
            answers = [_answer(remote) for remote in self._remotes]
        self.waiting = False
        obs = np.concatenate([a[0] for a in answers])
        rewards = np.concatenate([a[1] for a in answers])
        dones = np.concatenate([a[2] for a in answers])
        infos = [info for a in answers for info in a[3]]
        reset_infos = [info for a in answers for info in a[4]]
        for slot, (done, info) in enumerate(zip(dones, reset_infos)):
            if done:
                self.reset_infos[slot] = info
        return obs, rewards, dones, infos

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        if self._local is not None:
            self._local.close()
            return
        for remote in self._remotes:
            try:
                if self.waiting:
                    remote.recv()
                remote.send(("close", None))
                remote.recv()
            except (EOFError, BrokenPipeError, OSError):
                pass
        for proc in self._processes:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()

    def get_attr(self, attr_name: str, indices=None) -> list:
        return self._per_copy("get_attr", self._copy_of_slots(indices), attr_name)

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        copies = sorted(set(self._copy_of_slots(indices)))
        self._per_copy("set_attr", copies, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        """Called once per copy; the result is repeated for every slot of that copy."""
        slots_copies = self._copy_of_slots(indices)
        unique = sorted(set(slots_copies))
        out = dict(zip(unique, self._per_copy("env_method", unique, method_name,
                                              method_args, method_kwargs)))
        return [out[j] for j in slots_copies]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self):
        return self.env_method("render")


def make_parallel_vec_env(env_fn: Callable[[], Any], n_copies: int, n_workers: int = 0,
                          seed: int | None = None, start_method: str | None = None):
    """``n_copies`` copies of ``env_fn()`` as a `ParallelVecEnv`; with ``seed``, the first
    ``reset()`` resets copy ``j`` with ``seed + j``."""
    venv = ParallelVecEnv([env_fn] * n_copies, n_workers=n_workers, start_method=start_method)
    if seed is not None:
        venv.seed(seed)
    return venv


class BatchedVecEnv(VecEnv):
    """A stable-baselines3 ``VecEnv`` over a batched multi-agent env
    (`formation_mj.envs.transport_v0.TransportVectorEnv`): one slot per robot of every
    copy, ``num_envs = B × N``, one policy for all robots (parameter sharing), the copies'
    physics stepped together in C threads.

    The slots follow `ParallelVecEnv`'s rules (module docstring): copy b's robots are slots
    ``b·N … b·N + N − 1``; when a copy's episode ends all its slots report ``done`` with
    ``terminal_observation`` and ``TimeLimit.truncated = truncated and not terminated``, and
    the copy is already reset (the batched env auto-resets in the same step); ``seed(s)``
    makes the next ``reset()`` seed copy b with ``s + b``. A slot's info carries the per-robot
    figures ``place_error``, ``action_clipped`` and the copy's ``reward_<part>``s and
    ``diverged`` only where its episode ended (building B × N full dicts every step would
    cost more than the physics of a small batch). Same seed, same numbers as
    `ParallelVecEnv` over ``parallel_env`` copies (tests/test_transport_vector.py).
    """

    def __init__(self, venv):
        self.venv = venv
        self.n_copies, self.n_agents = venv.num_envs, venv.n_agents
        super().__init__(self.n_copies * self.n_agents, venv.single_observation_space,
                         venv.single_action_space)
        self._seed: int | None = None
        self._actions = None

    def seed(self, seed: int | None = None) -> list[int | None]:
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._seed = seed
        return [seed + b for b in range(self.n_copies) for _ in range(self.n_agents)]

    def reset(self):
        obs, infos = self.venv.reset(seed=self._seed)
        self._seed = None
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs.reshape(self.num_envs, -1)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.n_copies, self.n_agents, -1)

    def step_wait(self):
        obs, rewards, terminations, truncations, info = self.venv.step(self._actions)
        done = info["_final_observation"]
        dones = np.repeat(done, self.n_agents)
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        for b in np.flatnonzero(done):
            timeout = bool(truncations[b, 0] and not terminations[b, 0])
            for i in range(self.n_agents):
                infos[b * self.n_agents + i] = {
                    "terminal_observation": info["final_observation"][b, i].copy(),
                    "TimeLimit.truncated": timeout, "diverged": info["diverged"][b],
                    "place_error": float(info["place_error"][b, i]),
                    **{key: float(value[b]) for key, value in info.items() if key.startswith("reward_")}}
        return (obs.reshape(self.num_envs, -1), rewards.reshape(-1).astype(np.float32), dones, infos)

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self):
        return []
