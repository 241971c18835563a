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
    actions pre-drawn (target ≥ 1.5×), at the envs' default 10 ms physics step and at the
    scenario runs' 5 ms.
(2) batched env (``vector_env(num_envs=32)``): per copy-step time over the raw ``mj_step``
    time it contains (threads=1; target ≤ 1.05×), and 2 threads over 1 (target ≥ 1.8×): one
    env per protocol whose rounds alternate 1 and 2 threads (``env.batch.threads``), so the
    two settings step the same copies from the same memory.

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


def physics_mechanisms(repeats: int) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from mujoco import rollout

    env = transport_v0.vector_env(num_envs=32)
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape))
    sims = env.batch.sims
    models, datas = [s.model for s in sims], [s.data for s in sims]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(models[0], spec)
    state = np.empty((32, nstate))
    out = np.empty((32, 20, nstate))
    ctrl = np.stack([d.ctrl for d in datas])[:, None, :]
    pool = ThreadPoolExecutor(2)

    def threaded(n):
        def share(chunk):
            for k in chunk:
                mujoco.mj_step(models[k], datas[k], 20)
        if n == 1:
            share(range(32))
        else:
            list(pool.map(share, [range(0, 16), range(16, 32)]))

    runners = {n: rollout.Rollout(nthread=n) for n in (1, 2)}
    scratch = {n: [mujoco.MjData(models[0]) for _ in range(n)] for n in (1, 2)}

    def rolled(n):
        for k in range(32):
            mujoco.mj_getState(models[k], datas[k], state[k], spec)
        warm = np.stack([d.qacc_warmstart for d in datas])
        runners[n].rollout(models, scratch[n], state, ctrl, nstep=20, initial_warmstart=warm, state=out)
        for k in range(32):
            mujoco.mj_setState(models[k], datas[k], out[k, -1], spec)

    cases = {("threads", 1): lambda: threaded(1), ("threads", 2): lambda: threaded(2),
             ("rollout", 1): lambda: rolled(1), ("rollout", 2): lambda: rolled(2)}
    times = {name: [] for name in cases}
    for _ in range(repeats):
        for name, run in cases.items():
            start = time.perf_counter()
            for _ in range(5):
                run()
            times[name].append((time.perf_counter() - start) / 5)
    for (kind, n), t in times.items():
        print(f"    {kind:8s} {n} thread{'s' if n > 1 else ' '}: {min(t) * 1e3:6.1f} ms per batch step "
              f"({min(times[('threads', 1)]) / min(t):.2f}× threads, 1 thread)")
    for r in runners.values():
        r.close()
    pool.shutdown()
    env.close()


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
        rounds[(protocol, "10 ms")] = SingleRound(protocol)  # the envs' default physics step
        rounds[(protocol, "5 ms")] = SingleRound(protocol, conditions={"physics_timestep": 0.005})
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
        if dt == "10 ms":
            line += f" ({verdict(step / phys, 1.10, False)})"
        if vmas_step is not None:
            line += f"; {vmas_step / step:.2f}× VMAS" + (f" ({verdict(vmas_step / step, 1.5, True)})"
                                                         if dt == "10 ms" else "")
        print(line)

    print("\n(2) batched env, 32 copies: per copy-step time over the raw mj_step it contains; threads")
    print("    (one env per protocol, its rounds alternating 1 and 2 threads: the same copies, the same")
    print("    memory, no other batch competing for the caches)")
    for protocol in ("random", "tracking"):
        r = VectorRound(protocol, 32, 1)
        rounds = {1: [], 2: []}
        for _ in range(repeats):
            for threads in (1, 2):
                r.env.batch.threads = threads
                seconds, phys = r.run(max(steps // 4, 10))
                rounds[threads].append((seconds, phys))
        step1, phys1 = min(rounds[1])
        step2 = min(rounds[2])[0]
        print(f"    {protocol:8s} 1 thread : {32 * max(steps // 4, 10) / step1:6.0f} copy-steps/s, "
              f"ratio to mj_step {step1 / phys1:.3f}× ({verdict(step1 / phys1, 1.05, False)})")
        print(f"    {protocol:8s} 2 threads: {step1 / step2:.2f}× one thread "
              f"({verdict(step1 / step2, 1.8, True)})")
        r.env.close()
    print("\n(3) the copies' physics alone, 32 copies x one 0.1 s control step (20 mj_steps): Python")
    print("    threads calling mj_step on each copy's own MjData (what ThreadedMujocoBatch does) against")
    print("    mujoco.rollout with its persistent pool (state and warm start copied in, the last state")
    print("    copied back into each copy's MjData), interleaved rounds")
    physics_mechanisms(repeats)
    print(f"\nload average {os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()
