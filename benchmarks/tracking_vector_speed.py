"""Env steps/s of ``make_vec("formation_mj/Tracking-v0", num_envs=32)`` (the vector entry point,
`formation_mj.envs.tracking_v0.TrackingVectorEnv`) against 32 single envs in Gymnasium's
``SyncVectorEnv`` over ``gymnasium.make`` (``vectorization_mode="sync"``), same keywords, same
seed, same pre-drawn random actions (both are the same rollouts bit for bit; auto-resets,
next-step, are inside the timed ``step`` calls on both sides). Measured in interleaved rounds
in one process: each figure is the best round (a shared machine only ever slows a round down),
the median beside it; the ratio is vector / sync.

Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/tracking_vector_speed.py`` (``--backend
kinematic`` for the ideal unicycle, ``--num-envs``, ``--steps``, ``--rounds``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import gymnasium
import numpy as np

import formation_mj.envs  # noqa: F401  (registers the ids)
from formation_mj.envs import TRACKING_ID


def timed_steps(env, actions) -> float:
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--backend", default="mujoco", choices=("mujoco", "kinematic"))
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--steps", type=int, default=100, help="vector steps per round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    kwargs = {"backend": args.backend, "max_episode_steps": 200}  # a few auto-resets per run
    n = args.num_envs
    envs = {
        "make_vec (vector entry point)": gymnasium.make_vec(TRACKING_ID, num_envs=n,
                                                            vectorization_mode="vector_entry_point",
                                                            **kwargs),
        "SyncVectorEnv of gymnasium.make": gymnasium.make_vec(TRACKING_ID, num_envs=n,
                                                              vectorization_mode="sync", **kwargs),
    }
    for env in envs.values():
        env.reset(seed=0)
    rng = np.random.default_rng(0)
    seconds: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(args.rounds):
        actions = rng.uniform(-1, 1, (args.steps, n, 2)).astype(np.float32)
        for name, env in envs.items():
            seconds[name].append(timed_steps(env, actions))
    print(f"Tracking-v0, backend {args.backend}, num_envs {n}, {args.steps} steps x {args.rounds} "
          f"interleaved rounds, load average {os.getloadavg()[0]:.2f}")
    rates = {}
    for name, times in seconds.items():
        rates[name] = n * args.steps / min(times)
        median = n * args.steps / statistics.median(times)
        print(f"  {name:34s} {rates[name]:9.0f} env steps/s (median {median:.0f})")
    vec, sync = rates.values()
    print(f"  ratio vector / sync: {vec / sync:.2f}x")
    for env in envs.values():
        env.close()


if __name__ == "__main__":
    main()
