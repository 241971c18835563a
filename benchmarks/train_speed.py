"""How much of PPO training is the environment, and how much of that is physics (prints
figures; asserts nothing about time).

For each multi-agent task (``transport``, ``follow``) on its batched env — B copies in one
`formation_mj.rl.vec_env.BatchedVecEnv`, the path ``formation-mj train`` takes with
``--workers 0`` — one run of SB3 PPO (``MlpPolicy``, CPU, the project's `DEFAULT_PPO_KWARGS`:
mini-batches of 64, 10 epochs; a rollout of ``n_steps`` per slot) reports:

- env-steps/s (copy-steps: one step of all N robots of one copy) of the training run;
- the share of the run spent in the VecEnv's ``step_wait`` (the env: observations, rewards,
  physics) and, of the whole run, in ``mujoco.mj_step`` (the physics alone); the rest is
  PPO (the policy's forward passes while collecting, and its gradient updates);
- the same env stepped alone with random actions for as many copy-steps: its env-steps/s,
  the ceiling that training approaches as PPO's own cost goes to zero.

Every figure comes from one process, the env-alone round measured right after the training
round on the same copies. Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/train_speed.py
[--quick]`` (``--quick``: one short rollout, for a smoke run).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import mujoco
import numpy as np


class Timer:
    """Sums the time of the calls it wraps."""

    def __init__(self):
        self.seconds = 0.0

    def wrap(self, function):
        clock = time.perf_counter

        def timed(*args, **kwargs):
            start = clock()
            try:
                return function(*args, **kwargs)
            finally:
                self.seconds += clock() - start
        return timed


def measure(task: str, copies: int, n_steps: int, rollouts: int) -> dict:
    import torch
    from stable_baselines3 import PPO

    from formation_mj.envs import follow_v0, transport_v0
    from formation_mj.rl.training import DEFAULT_PPO_KWARGS
    from formation_mj.rl.vec_env import BatchedVecEnv

    torch.set_num_threads(1)
    module = {"transport": transport_v0, "follow": follow_v0}[task]
    venv = BatchedVecEnv(module.vector_env(num_envs=copies, threads=1))
    n_agents = venv.n_agents
    env_timer, physics_timer = Timer(), Timer()
    raw_step_wait, raw_mj_step = venv.step_wait, mujoco.mj_step
    venv.step_wait = env_timer.wrap(raw_step_wait)
    mujoco.mj_step = physics_timer.wrap(raw_mj_step)  # the backends look it up at every call
    try:
        model = PPO("MlpPolicy", venv, **dict(DEFAULT_PPO_KWARGS, n_steps=n_steps), seed=0, device="cpu",
                    verbose=0)
        timesteps = n_steps * venv.num_envs * rollouts  # SB3 timesteps are slot (agent) steps
        start = time.perf_counter()
        model.learn(total_timesteps=timesteps)
        train_s = time.perf_counter() - start
        copy_steps = timesteps // n_agents
        trained = {"env": env_timer.seconds, "physics": physics_timer.seconds}
        # the same copies alone, random actions, as many copy-steps
        env_timer.seconds = physics_timer.seconds = 0.0
        rng = np.random.default_rng(0)
        venv.reset()
        start = time.perf_counter()
        for _ in range(copy_steps // copies):
            venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)).astype(np.float32))
        alone_s = time.perf_counter() - start
    finally:
        mujoco.mj_step = raw_mj_step
        venv.close()
    return {"task": task, "copies": copies, "agents": n_agents, "copy_steps": copy_steps,
            "train_rate": copy_steps / train_s, "env_share": trained["env"] / train_s,
            "physics_share": trained["physics"] / train_s, "alone_rate": copy_steps / alone_s,
            "alone_physics_share": physics_timer.seconds / alone_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="one short rollout (a smoke run)")
    args = parser.parse_args()
    copies, n_steps, rollouts = (4, 32, 1) if args.quick else (16, 128, 3)
    print(f"PPO on the batched envs, {copies} copies, rollouts of {n_steps} steps per slot x "
          f"{rollouts}; {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    for task in ("transport", "follow"):
        r = measure(task, copies, n_steps, rollouts)
        print(f"{r['task']:9s} ({r['agents']} agents): training {r['train_rate']:6.0f} env-steps/s "
              f"(env {100 * r['env_share']:4.1f} % of it, physics {100 * r['physics_share']:4.1f} %); "
              f"the env alone {r['alone_rate']:6.0f} env-steps/s (physics "
              f"{100 * r['alone_physics_share']:4.1f} %): training runs at "
              f"{r['train_rate'] / r['alone_rate']:.2f}x the env's own speed")
    print(f"load average {os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()
