"""Env-steps/s of ``transport_v0.vector_env(backend="warp")`` for B = 1, 2, 4, … 8192, beside the
CPU MuJoCo vector env (``backend="mujoco"``, one thread) at the same B, interleaved in one run.

    python benchmarks/warp_scaling.py [--device cpu|cuda:0] [--max-copies 8192] [--steps 5]
                                      [--rounds 2] [--step-limit 3]

On whatever Warp device it finds (its default: the first GPU, else the CPU; ``--device`` picks
one) and says which. For each B both envs are built and reset (seed 0), stepped once (Warp
loads its kernels; a CUDA graph is captured on its second step), then ``--rounds`` rounds of
``--steps`` random-action steps each, Warp and CPU alternating, so both see the same machine
load; the figure is the best round. B doubles until one env step of either takes more than
``--step-limit`` seconds; the batch sizes not run are printed with the reason. Prints figures,
asserts nothing (docs/scaling.md has the measured ones).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def rate(env, steps: int, rng: np.random.Generator) -> float:
    """Env-steps/s (copies × steps / s) of ``steps`` random-action steps."""
    actions = rng.uniform(-1.0, 1.0, (steps, env.num_envs, env.n_agents, 2))
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return env.num_envs * steps / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default=None, help="Warp device (default: Warp's default device)")
    ap.add_argument("--max-copies", type=int, default=8192)
    ap.add_argument("--steps", type=int, default=5, help="env steps per timed round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--step-limit", type=float, default=3.0,
                    help="stop doubling B when one env step takes longer than this [s]")
    args = ap.parse_args()

    import mujoco
    import mujoco_warp
    import warp as wp

    from formation_mj.envs import transport_v0

    wp.config.quiet = True
    device = wp.get_device(args.device)
    print(f"mujoco {mujoco.__version__}, mujoco-warp {mujoco_warp.__version__}, warp-lang {wp.__version__}; "
          f"Warp device {device.alias} ({device.name})")
    if not device.is_cuda:
        print("no GPU here: these are Warp's CPU-device figures (a development and test target, not a "
              "fast one)")
    print(f"{'B':>6} {'warp env-steps/s':>17} {'cpu env-steps/s':>16} {'warp/cpu':>9} {'warp step [s]':>14}")
    rng = np.random.default_rng(0)
    sizes = [1 << k for k in range(14) if 1 << k <= args.max_copies]
    for k, b in enumerate(sizes):
        envs = {"warp": transport_v0.vector_env(num_envs=b, backend="warp", device=args.device),
                "cpu": transport_v0.vector_env(num_envs=b)}
        for env in envs.values():
            env.reset(seed=0)
            rate(env, 2, rng)  # kernels loaded, graph captured, caches warm
        best = {"warp": 0.0, "cpu": 0.0}
        for _ in range(args.rounds):
            for name, env in envs.items():
                best[name] = max(best[name], rate(env, args.steps, rng))
        for env in envs.values():
            env.close()
        step_s = b / best["warp"]
        print(f"{b:>6} {best['warp']:>17.1f} {best['cpu']:>16.1f} {best['warp'] / best['cpu']:>9.2f} "
              f"{step_s:>14.3f}")
        slowest = max(b / best["warp"], b / best["cpu"])
        if slowest > args.step_limit and k + 1 < len(sizes):
            rest = ", ".join(str(s) for s in sizes[k + 1:])
            print(f"skipped B = {rest}: one env step took {slowest:.1f} s at B = {b} "
                  f"(> --step-limit {args.step_limit} s; it grows about linearly with B here)")
            break


if __name__ == "__main__":
    main()
