#!/usr/bin/env python3
"""Soak: a million env steps across every env, preset, backend and the vector envs, with
random, extreme and bang-bang actions; prints what went wrong (nothing should).

    python benchmarks/soak.py                 # 10^6 env steps (every copy of a vector env counts)
    python benchmarks/soak.py --steps 20000   # a quick look

Each configuration — transport_v0, follow_v0 and Tracking-v0 on both backends under every
preset, and the transport and tracking vector envs — steps its share of the total with three
kinds of actions in turn: uniform in [-1, 1], extreme (uniform in ±1e6: clipped), and
bang-bang (±1 flipping every step); episodes reset when they end. Counted: observations or
rewards that are not finite, exceptions, episodes that ended in a physics divergence (the
plausibility monitor's or MuJoCo's), and the process's resident memory at the start and the
end (its growth: leaks). Prints one line per configuration and a total; asserts nothing.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
import traceback
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

PRESETS = ("nominal", "slippery", "saturated", "slippery+saturated")
KINDS = ("random", "extreme", "bang-bang")


def _rss_mb() -> float:
    """The resident memory now [MB] (Linux /proc; elsewhere the peak)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _actions(kind: str, rng, shape, k: int) -> np.ndarray:
    if kind == "random":
        return rng.uniform(-1.0, 1.0, shape).astype(np.float32)
    if kind == "extreme":
        return rng.uniform(-1e6, 1e6, shape).astype(np.float32)
    return (np.where((np.arange(shape[-1]) + k) % 2 == 0, 1.0, -1.0).astype(np.float32)
            * np.ones(shape, np.float32))


def _parallel(make, steps: int, seed: int) -> dict:
    env = make()
    rng = np.random.default_rng(seed)
    out = {"steps": 0, "nan": 0, "diverged": 0, "episodes": 0}
    obs, _ = env.reset(seed=seed)
    k = 0
    while out["steps"] < steps:
        kind = KINDS[(out["steps"] * len(KINDS)) // max(steps, 1) % len(KINDS)]
        actions = {a: _actions(kind, rng, (2,), k) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        k += 1
        out["steps"] += 1
        out["nan"] += int(not all(np.isfinite(o).all() for o in obs.values())) + \
            int(not all(np.isfinite(r) for r in rewards.values()))
        if any(terms.values()) or any(truncs.values()):
            out["episodes"] += 1
            out["diverged"] += int(infos[env.possible_agents[0]].get("diverged") is not None)
            obs, _ = env.reset()
    env.close()
    return out


def _gym(make, steps: int, seed: int) -> dict:
    env = make()
    rng = np.random.default_rng(seed)
    out = {"steps": 0, "nan": 0, "diverged": 0, "episodes": 0}
    obs, _ = env.reset(seed=seed)
    k = 0
    while out["steps"] < steps:
        kind = KINDS[(out["steps"] * len(KINDS)) // max(steps, 1) % len(KINDS)]
        obs, reward, term, trunc, info = env.step(_actions(kind, rng, (2,), k))
        k += 1
        out["steps"] += 1
        out["nan"] += int(not np.isfinite(obs).all()) + int(not np.isfinite(reward))
        if term or trunc:
            out["episodes"] += 1
            out["diverged"] += int(info.get("diverged") is not None)
            obs, _ = env.reset()
    env.close()
    return out


def _vector(make, copies: int, steps: int, seed: int, shape_of) -> dict:
    env = make()
    rng = np.random.default_rng(seed)
    out = {"steps": 0, "nan": 0, "diverged": 0, "episodes": 0}
    env.reset(seed=seed)
    k = 0
    while out["steps"] < steps:
        kind = KINDS[(out["steps"] * len(KINDS)) // max(steps, 1) % len(KINDS)]
        obs, rewards, terms, truncs, infos = env.step(_actions(kind, rng, shape_of(env), k))
        k += 1
        out["steps"] += copies
        out["nan"] += int(not np.isfinite(obs).all()) + int(not np.isfinite(rewards).all())
        ended = (np.asarray(terms).reshape(copies, -1).any(axis=1)
                 | np.asarray(truncs).reshape(copies, -1).any(axis=1))
        out["episodes"] += int(ended.sum())
        diverged = infos.get("diverged")
        if diverged is not None:
            out["diverged"] += int(sum(d is not None for d in np.asarray(diverged, dtype=object).ravel()))
    env.close()
    return out


def configurations():
    import gymnasium

    import formation_mj  # noqa: F401 (ids)
    from formation_mj.envs import follow_v0, transport_v0

    for backend in ("mujoco", "kinematic"):
        for preset in PRESETS:
            yield (f"transport_v0 {backend} {preset}", 1.0,
                   lambda b=backend, p=preset: ("parallel",
                                                lambda: transport_v0.parallel_env(backend=b, preset=p)))
            yield (f"follow_v0 {backend} {preset}", 1.0,
                   lambda b=backend, p=preset: ("parallel",
                                                lambda: follow_v0.parallel_env(backend=b, preset=p)))
            yield (f"Tracking-v0 {backend} {preset}", 0.5,
                   lambda b=backend, p=preset: ("gym",
                                                lambda: gymnasium.make("formation_mj/Tracking-v0", backend=b,
                                                                       preset=p)))
    yield ("transport vector x16 mujoco randomized", 3.0,
           lambda: ("vector16", lambda: transport_v0.vector_env(
               num_envs=16, randomize={"floor_friction": (0.05, 1.0), "voltage_scale": (0.35, 1.0),
                                       "command_delay": (0.0, 0.3), "command_loss": (0.0, 0.5)})))
    yield ("Tracking-v0 vector x32 mujoco slippery", 2.0,
           lambda: ("vector32", lambda: gymnasium.make_vec("formation_mj/Tracking-v0", num_envs=32,
                                                           vectorization_mode="vector_entry_point",
                                                           preset="slippery")))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="env steps in all (default 10^6)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    configs = list(configurations())
    weight = sum(w for _, w, _ in configs)
    totals = {"steps": 0, "nan": 0, "diverged": 0, "episodes": 0, "exceptions": 0}
    started = time.perf_counter()
    start_rss = None
    for i, (name, w, build) in enumerate(configs):
        steps = max(1, int(args.steps * w / weight))
        kind, make = build()
        t0 = time.perf_counter()
        try:
            if kind == "parallel":
                out = _parallel(make, steps, args.seed + i)
            elif kind == "gym":
                out = _gym(make, steps, args.seed + i)
            elif kind == "vector16":
                out = _vector(make, 16, steps, args.seed + i, lambda env: (16, env.n_agents, 2))
            else:
                out = _vector(make, 32, steps, args.seed + i, lambda env: (32, 2))
            out["exceptions"] = 0
        except Exception:  # noqa: BLE001 — counted and shown, the soak goes on
            traceback.print_exc()
            out = {"steps": 0, "nan": 0, "diverged": 0, "episodes": 0, "exceptions": 1}
        for key in totals:
            totals[key] += out.get(key, 0)
        if start_rss is None:  # after the first configuration: MuJoCo, torch and the renderer loaded
            start_rss = _rss_mb()
        print(f"{name:45s} {out['steps']:>8,} steps {out['episodes']:>6,} episodes  NaN {out['nan']}  "
              f"diverged {out['diverged']}  exceptions {out['exceptions']}  "
              f"({time.perf_counter() - t0:.0f} s, "
              f"RSS {_rss_mb():.0f} MB)", flush=True)
    wall = time.perf_counter() - started
    print(f"total: {totals['steps']:,} env steps, {totals['episodes']:,} episodes, NaN {totals['nan']}, "
          f"exceptions {totals['exceptions']}, divergences {totals['diverged']}; RSS {start_rss:.0f} -> "
          f"{_rss_mb():.0f} MB; {wall / 60:.1f} min")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
