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

With BenchMARL installed (the ``benchmarl`` extra), each task also runs MAPPO through
BenchMARL's ``Experiment`` on the same copies (`formation_mj.benchmarl`: the same vector env
as a batched TorchRL env), interleaved with the SB3 run in the same process, and both report
the env-steps/s their collector sees (the collection phase alone: policy forward passes and
env steps, no gradient updates) beside the whole run's. The two train alike: rollouts of
``n_steps`` per copy, 10 epochs, mini-batches of about 64 agent-samples (BenchMARL's
mini-batches hold whole copy-steps: 64 // N of them).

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
        collect_timer = Timer()
        model.collect_rollouts = collect_timer.wrap(model.collect_rollouts)
        timesteps = n_steps * venv.num_envs * rollouts  # SB3 timesteps are slot (agent) steps
        start = time.perf_counter()
        model.learn(total_timesteps=timesteps)
        train_s = time.perf_counter() - start
        copy_steps = timesteps // n_agents
        trained = {"env": env_timer.seconds, "physics": physics_timer.seconds,
                   "collect": collect_timer.seconds}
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
            "train_rate": copy_steps / train_s, "collect_rate": copy_steps / trained["collect"],
            "env_share": trained["env"] / train_s,
            "physics_share": trained["physics"] / train_s, "alone_rate": copy_steps / alone_s,
            "alone_physics_share": physics_timer.seconds / alone_s}


def measure_benchmarl(task: str, copies: int, n_steps: int, rollouts: int) -> dict:
    """MAPPO through BenchMARL's Experiment on ``copies`` copies of ``task`` (its TorchRL env,
    `formation_mj.benchmarl.FormationTorchEnv`), ``rollouts`` iterations of ``n_steps`` per
    copy: env-steps/s of the whole run and of its collector (BenchMARL's own timers, read
    from its CSV logs), no evaluation, no checkpoint."""
    import tempfile
    from pathlib import Path

    import torch

    from formation_mj.benchmarl.train import train

    torch.set_num_threads(1)
    n_agents = {"transport": 5, "follow": 3}[task]
    frames = copies * n_steps
    experiment = {"max_n_frames": None, "max_n_iters": rollouts,
                  "on_policy_collected_frames_per_batch": frames, "on_policy_n_envs_per_worker": copies,
                  "on_policy_n_minibatch_iters": 10, "on_policy_minibatch_size": max(1, 64 // n_agents),
                  "evaluation": False,
                  "checkpoint_at_end": False, "create_json": False, "lr": 3e-4}
    with tempfile.TemporaryDirectory() as tmp:
        record = train(task, "mappo", Path(tmp), seed=0, experiment_overrides=experiment)
        scalars = Path(tmp) / record["experiment"] / record["experiment"] / "scalars"
        timers = {name: sum(float(row.split(",")[1]) for row in (scalars / f"timers_{name}.csv").read_text()
                            .splitlines() if row) for name in ("collection_time", "iteration_time")}
    return {"task": task, "copies": copies, "agents": n_agents, "copy_steps": record["frames"],
            "train_rate": record["frames"] / timers["iteration_time"],
            "collect_rate": record["frames"] / timers["collection_time"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="one short rollout (a smoke run)")
    args = parser.parse_args()
    copies, n_steps, rollouts = (4, 32, 1) if args.quick else (16, 128, 3)
    print(f"PPO on the batched envs, {copies} copies, rollouts of {n_steps} steps per slot x "
          f"{rollouts}; {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
    try:
        import benchmarl  # noqa: F401  (the `benchmarl` extra)
        with_benchmarl = True
    except ImportError:
        with_benchmarl = False
        print("(BenchMARL not installed: SB3 only; pip install 'formation-mj[benchmarl]')")
    for task in ("transport", "follow"):
        r = measure(task, copies, n_steps, rollouts)
        print(f"{r['task']:9s} ({r['agents']} agents): training {r['train_rate']:6.0f} env-steps/s "
              f"(env {100 * r['env_share']:4.1f} % of it, physics {100 * r['physics_share']:4.1f} %); "
              f"the env alone {r['alone_rate']:6.0f} env-steps/s (physics "
              f"{100 * r['alone_physics_share']:4.1f} %): training runs at "
              f"{r['train_rate'] / r['alone_rate']:.2f}x the env's own speed")
        if with_benchmarl:
            m = measure_benchmarl(task, copies, n_steps, rollouts)
            print(f"{'':9s} collector env-steps/s: SB3 PPO {r['collect_rate']:6.0f}, BenchMARL MAPPO "
                  f"{m['collect_rate']:6.0f} ({m['collect_rate'] / r['collect_rate']:.2f}x); whole run: "
                  f"SB3 {r['train_rate']:6.0f}, BenchMARL {m['train_rate']:6.0f} "
                  f"({m['train_rate'] / r['train_rate']:.2f}x)")
    print(f"load average {os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()
