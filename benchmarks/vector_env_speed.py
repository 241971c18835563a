"""Speed of transport_v0 single and batched against the MuJoCo physics it contains and VMAS
(prints figures with their targets; asserts nothing about time).

Every figure is a ratio of two things measured in one run, in interleaved rounds (best of
the rounds: on a shared machine other processes only ever slow a round down):

(1) single env (``parallel_env``, 5 Burgers, 0.1 s control step): the time of ``env.step``
    over the ``mujoco.mj_step`` time it contains. ``mj_step`` is wrapped by a timer in the
    backend modules' namespace, so the contained physics is measured on the very steps
    timed (one ``mj_step(model, data, nstep)`` call per control step under the in-physics
    wheel-speed loop; the timer's own cost, ~0.2 us, is printed). Target ≤ 1.10×. Beside
    it, env steps/s against VMAS ``transport`` (4 holonomic agents) with one env, its
    actions pre-drawn (target ≥ 1.5×), and the same at ``physics_timestep`` 10 ms.
(2) batched env (``vector_env(num_envs=32)``): per copy-step time over the raw ``mj_step``
    time it contains (threads=1; target ≤ 1.05×), and 2 threads over 1 (target ≥ 1.8×).

Actions: ``random`` (uniform in [-1, 1]², the robots scatter, episodes end every ~70 steps
and auto-reset inside the timed steps) and ``tracking`` (a proportional law on each
robot's own place error, computed with numpy outside the timed region: the formation
drives along carrying the box, the regime a trained policy lives in).

Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/vector_env_speed.py [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import mujoco
import numpy as np

from formation_mj.envs import transport_v0


class PhysicsTimer:
    """Wraps ``mujoco.mj_step`` (which the backends look up on the module at every call)
    and sums its time."""

    def __init__(self):
        self.seconds = 0.0
        self._raw = mujoco.mj_step

    def __enter__(self):
        raw, clock = self._raw, time.perf_counter

        def timed(model, data, nstep=1):
            start = clock()
            raw(model, data, nstep)
            self.seconds += clock() - start
        mujoco.mj_step = timed  # the backends look it up on the module at every call
        return self

    def __exit__(self, *exc):
        mujoco.mj_step = self._raw

    def cost_us(self) -> float:
        """What one timed call adds over a bare one [us]."""
        m = mujoco.MjModel.from_xml_string("<mujoco/>")
        d = mujoco.MjData(m)
        n = 20000
        start = time.perf_counter()
        for _ in range(n):
            self._raw(m, d, 1)
        bare = time.perf_counter() - start
        with self:
            start = time.perf_counter()
            for _ in range(n):
                mujoco.mj_step(m, d, 1)
            wrapped = time.perf_counter() - start
        return (wrapped - bare) / n * 1e6


def tracking_actions(obs: np.ndarray, layout) -> np.ndarray:
    """A proportional law on each robot's own place error (robot frame), [..., 2]."""
    error = obs[..., layout.slice("place_error")]
    actions = np.empty(obs.shape[:-1] + (2,))
    actions[..., 0] = 0.5 + 4.0 * error[..., 0]
    actions[..., 1] = 6.0 * np.arctan2(error[..., 1], np.maximum(error[..., 0], 0.05))
    return np.clip(actions, -1.0, 1.0)


class SingleRound:
    """``steps`` steps of one parallel env; returns (step seconds, mj_step seconds)."""

    def __init__(self, protocol: str, **kwargs):
        self.env = transport_v0.parallel_env(**kwargs)
        self.protocol = protocol
        self.rng = np.random.default_rng(0)
        self.obs, _ = self.env.reset(seed=0)

    def run(self, steps: int) -> tuple[float, float]:
        env, agents = self.env, self.env.possible_agents
        layout = env.observation_layout
        total = 0.0
        with PhysicsTimer() as physics:
            for _ in range(steps):
                if self.protocol == "random":
                    rows = self.rng.uniform(-1, 1, (len(agents), 2))
                else:
                    rows = tracking_actions(np.stack([self.obs[a] for a in agents]), layout)
                actions = {a: rows[i] for i, a in enumerate(agents)}
                start = time.perf_counter()
                self.obs, _, terms, truncs, _ = env.step(actions)
                total += time.perf_counter() - start
                if terms[agents[0]] or truncs[agents[0]]:
                    self.obs, _ = env.reset()
        return total, physics.seconds


class VectorRound:
    def __init__(self, protocol: str, num_envs: int, threads: int, **kwargs):
        self.env = transport_v0.vector_env(num_envs=num_envs, threads=threads, **kwargs)
        self.protocol = protocol
        self.rng = np.random.default_rng(0)
        self.obs, _ = self.env.reset(seed=0)

    def run(self, steps: int) -> tuple[float, float]:
        env = self.env
        total = 0.0
        with PhysicsTimer() as physics:
            for _ in range(steps):
                if self.protocol == "random":
                    actions = self.rng.uniform(-1, 1, env.action_space.shape)
                else:
                    actions = tracking_actions(self.obs, env.observation_layout)
                start = time.perf_counter()
                self.obs = env.step(actions)[0]
                total += time.perf_counter() - start
        return total, physics.seconds


class VmasRound:
    def __init__(self):
        import torch
        import vmas

        torch.set_num_threads(1)
        self.env = vmas.make_env("transport", num_envs=1, device="cpu", continuous_actions=True, seed=0)
        self.env.reset()
        self.actions = [[self.env.get_random_action(agent) for agent in self.env.agents] for _ in range(64)]

    def run(self, steps: int) -> tuple[float, float]:
        start = time.perf_counter()
        for k in range(steps):
            self.env.step(self.actions[k % len(self.actions)])
        return time.perf_counter() - start, 0.0


def best(rounds, steps: int, repeats: int) -> dict:
    """Interleaved rounds of every entry of ``rounds``; the best seconds per step of each."""
    per_step = {name: [] for name in rounds}
    physics = {name: [] for name in rounds}
    for _ in range(repeats):
        for name, r in rounds.items():
            seconds, phys = r.run(steps)
            per_step[name].append(seconds / steps)
            physics[name].append(phys / steps)
    out = {}
    for name in rounds:
        k = int(np.argmin(per_step[name]))
        out[name] = (per_step[name][k], physics[name][k])
    return out


def verdict(value: float, target: float, above: bool) -> str:
    ok = value >= target if above else value <= target
    return f"target {'≥' if above else '≤'} {target:g}×: {'met' if ok else 'NOT met'}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    steps, repeats = (40, 3) if args.quick else (150, 5)
    print(f"formation_mj vector env speed: Python {platform.python_version()}, mujoco {mujoco.__version__}, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}")
    print(f"    mj_step timer adds {PhysicsTimer().cost_us():.2f} us per call")

    print("\n(1) single env, 5 Burgers, control_dt 0.1 s: env.step over the mj_step it contains")
    rounds = {}
    for protocol in ("random", "tracking"):
        rounds[(protocol, "5 ms")] = SingleRound(protocol)
        rounds[(protocol, "10 ms")] = SingleRound(protocol, conditions={"physics_timestep": 0.01})
    try:
        rounds[("vmas", "")] = VmasRound()
    except ImportError:
        print("    vmas not importable: the VMAS rows are skipped (pip install vmas into the venv)")
    results = best(rounds, steps, repeats)
    vmas_step = results.get(("vmas", ""), (None, None))[0]
    for (protocol, dt), (step, phys) in results.items():
        if protocol == "vmas":
            print(f"    VMAS transport, 4 agents, one env, pre-drawn actions: {1 / step:7.0f} steps/s")
            continue
        line = (f"    {protocol:8s} physics {dt:5s}: {1 / step:6.0f} steps/s, step {step * 1e6:6.0f} us, "
                f"mj_step {phys * 1e6:6.0f} us, ratio {step / phys:.3f}×")
        if dt == "5 ms":
            line += f" ({verdict(step / phys, 1.10, False)})"
        if vmas_step is not None:
            line += f"; {vmas_step / step:.2f}× VMAS" + (f" ({verdict(vmas_step / step, 1.5, True)})" if dt == "5 ms" else "")
        print(line)

    print("\n(2) batched env, 32 copies: per copy-step time over the raw mj_step it contains; threads")
    rounds = {}
    for protocol in ("random", "tracking"):
        rounds[(protocol, 1)] = VectorRound(protocol, 32, 1)
        rounds[(protocol, 2)] = VectorRound(protocol, 32, 2)
    results = best(rounds, max(steps // 4, 10), repeats)
    for protocol in ("random", "tracking"):
        step1, phys1 = results[(protocol, 1)]
        step2, _ = results[(protocol, 2)]
        print(f"    {protocol:8s} 1 thread : {32 / step1:6.0f} copy-steps/s, per copy-step {step1 / 32 * 1e6:6.0f} us, "
              f"mj_step {phys1 / 32 * 1e6:6.0f} us, ratio {step1 / phys1:.3f}× ({verdict(step1 / phys1, 1.05, False)})")
        print(f"    {protocol:8s} 2 threads: {32 / step2:6.0f} copy-steps/s, {step1 / step2:.2f}× one thread "
              f"({verdict(step1 / step2, 1.8, True)})")
    for r in rounds.values():
        r.env.close()
    print(f"\nload average {os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()
