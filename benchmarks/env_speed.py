"""Speed of the Gymnasium / PettingZoo environments (prints figures; asserts nothing about time).

(a) Single env: env steps/s of ``transport_v0`` (mujoco backend, 5 robots = default, and 4)
    under three action protocols:

    - ``random``: every agent's action uniform in [-1, 1]^2, fresh each step (numpy). The
      robots scatter: the episode ends on a collision or a dropped box every ~70 steps.
    - ``near-zero``: uniform in [-0.01, 0.01]^2. The robots stand still under the box; the
      contact solver converges at once from its warm start, so this is the cheap case.
    - ``controller``: the seed 000 saturated tracking law as a policy
      (``formation_mj.rl.policies.make("s000_saturated_tracking", env)``, centralized, from
      ``env.state()``): the formation drives along the reference carrying the box smoothly,
      the regime a policy that has learnt the task lives in. Skipped when
      ``formation_mj.rl.policies`` cannot be imported.

    Actions are made outside the timed region; only ``env.step`` calls are timed ("step
    only"); resets happen when an episode ends, are timed separately and excluded from
    steps/s (ms per reset is printed, and steps/s with resets included beside it).
(b) Vector of envs on worker processes (spawn), 1 vs 2 workers, total env steps/s:
    ``formation_mj/Tracking-v0`` in ``gymnasium.vector.AsyncVectorEnv`` (random actions from
    a pre-drawn array; autoreset happens inside ``step``, so resets are included), and
    ``transport_v0`` (5 robots) in lock-step pipe workers of this script (SubprocVecEnv
    style: one "step" message per env, wait for all; each worker makes its own actions (random:
    a few us; controller: the policy's ~70 us, inside the timed round) and resets its env
    itself when the episode ends, included). The 1- and 2-worker vectors are alive together
    and measured in alternating rounds.
(c) Overhead of an env step over the raw physics it runs: on the same steps as (a), the
    instance's ``sim._advance`` and ``sim.step`` are wrapped with timers, giving per env step
    the time in ``mujoco.mj_step`` (``loops_per_control`` calls of ``steps_per_loop`` physics
    steps), in the simulator's Python (wheel-speed loop, checks) and in the env (action
    checks, observations, rewards, infos). The wrappers cost ~2 timer calls per loop,
    printed (well under 1 % of a step).
(d) When ``vmas`` is importable: VMAS's ``transport`` scenario on CPU, 4 agents, num_envs=1,
    its default 0.1 s step (1 substep), actions from VMAS's own ``get_random_action``
    (pre-drawn, outside the timed region; a row with ``get_random_action`` inside the timed
    loop, as a naive loop measures VMAS, is printed for reference), against ``transport_v0`` with
    n_robots=4 and control_dt=0.1 under the protocols above, in interleaved rounds in one process.
    Step-only, resets excluded on both sides. VMAS's cost does not depend on the actions
    (dense tensor ops over all entity pairs); the like-for-like protocol is ``random``
    against ``random``; ``controller`` is the regime training spends its time in once a policy
    holds the formation.

Every figure is the best of several interleaved rounds (the median is printed beside it in
(a)): on a shared machine other processes only ever slow a round down, and interleaving the
things compared makes a change of load hit all of them. The script prints the load average
and, before (b), how many CPUs other processes leave idle.

``--what-if`` adds rows for proposals, not the shipped configuration: ``sparse`` forces the
constraint Jacobian sparse on the instance (``sim.model.opt.jacobian = mjJAC_SPARSE``;
MuJoCo's ``auto`` picks dense below 60 dofs and 5 Burgers + box have 46; same physics to
round-off), ``sparse+10ms`` adds ``conditions={"physics_timestep": 0.01}`` (the
speed-vs-fidelity table of docs/physics.md finds 10 ms as accurate as 5 ms on its probes).

Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/env_speed.py`` (``--quick`` for less;
about 30 s and 2 minutes on 2 cores, with ``--what-if``).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import io
import multiprocessing as mp
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import mujoco  # noqa: E402

from formation_mj.envs import TRACKING_ID, transport_v0  # noqa: E402

PROTOCOLS = ("random", "near-zero", "controller")
CONTROLLER = "s000_saturated_tracking"


def protocols() -> tuple[str, ...]:
    try:
        import formation_mj.rl.policies  # noqa: F401
    except ImportError:
        return PROTOCOLS[:2]
    return PROTOCOLS


# --- action protocols ------------------------------------------------------------------

class Actions:
    """Makes the action dict of one protocol for a transport_v0 env."""

    def __init__(self, env, protocol: str, seed: int):
        if protocol not in PROTOCOLS:
            raise ValueError(f"unknown protocol {protocol!r}")
        self.protocol = protocol
        self.agents = env.possible_agents
        self.rng = np.random.default_rng(seed)
        self.policy = None
        if protocol == "controller":
            from formation_mj.rl import policies

            self.policy = policies.make(CONTROLLER, env)

    def reset(self, observations: dict, infos: dict) -> None:
        if self.policy is not None:
            self.policy.reset(observations, infos)

    def __call__(self, observations: dict, infos: dict) -> dict:
        if self.protocol == "random":
            return as_dict(self.rng.uniform(-1.0, 1.0, (len(self.agents), 2)).astype(np.float32), self.agents)
        if self.protocol == "near-zero":
            return as_dict(self.rng.uniform(-0.01, 0.01, (len(self.agents), 2)).astype(np.float32),
                           self.agents)
        return self.policy.act(observations, infos)


def as_dict(actions: np.ndarray, agents) -> dict:
    return {a: actions[i] for i, a in enumerate(agents)}


WHAT_IFS = ("sparse", "sparse+10ms")


def make_transport(variant: str | None = None, **kwargs):
    """transport_v0 as shipped (variant None) or with a what-if change on the instance."""
    if variant == "sparse+10ms":
        kwargs["conditions"] = {**kwargs.get("conditions", {}), "physics_timestep": 0.01}
    env = transport_v0.parallel_env(**kwargs)
    if variant in WHAT_IFS:
        env.sim.model.opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE
    elif variant is not None:
        raise ValueError(f"unknown variant {variant!r}")
    return env


def label(n: int, variant: str | None) -> str:
    return f"N={n}" + (f" {variant}*" if variant else "")


def idle_cpus(seconds: float = 1.0) -> float:
    """CPUs left idle by everything else on the machine over a short window (/proc/stat)."""
    def read():
        with open("/proc/stat") as f:
            fields = [float(x) for x in f.readline().split()[1:]]
        return fields[3] + fields[4], sum(fields)  # idle + iowait, total
    try:
        idle0, total0 = read()
        time.sleep(seconds)
        idle1, total1 = read()
    except OSError:
        return float("nan")
    return os.cpu_count() * (idle1 - idle0) / (total1 - total0)


# --- (a) + (c): single env, instrumented -------------------------------------------------

class Instrumented:
    """A transport_v0 env stepping one protocol, with timers on the instance's simulator."""

    def __init__(self, env, protocol: str, seed: int):
        self.env, self.agents = env, env.possible_agents
        self.actions = Actions(env, protocol, seed)
        sim = env.sim
        self.physics = self.simulator = 0.0
        advance, sim_step = sim._advance, sim.step

        def timed_advance(nstep):
            t0 = time.perf_counter()
            advance(nstep)
            self.physics += time.perf_counter() - t0

        def timed_step(*args, **kwargs):
            t0 = time.perf_counter()
            sim_step(*args, **kwargs)
            self.simulator += time.perf_counter() - t0

        sim._advance, sim.step = timed_advance, timed_step  # instance attributes only
        self.obs, self.infos = env.reset(seed=seed)
        self.actions.reset(self.obs, self.infos)

    def run(self, steps: int) -> dict:
        env = self.env
        self.physics = self.simulator = 0.0
        step_time = reset_time = 0.0
        ends = 0
        for _ in range(steps):
            action = self.actions(self.obs, self.infos)
            t0 = time.perf_counter()
            self.obs, _, _, _, self.infos = env.step(action)
            step_time += time.perf_counter() - t0
            if not env.agents:
                ends += 1
                t0 = time.perf_counter()
                self.obs, self.infos = env.reset()
                reset_time += time.perf_counter() - t0
                self.actions.reset(self.obs, self.infos)
        return dict(steps=steps, step=step_time, reset=reset_time, ends=ends,
                    physics=self.physics, simulator=self.simulator)


def best(rates: list[float]) -> float:
    """Best round: other processes on the machine only ever slow a round down."""
    return max(rates)


def summarize(rounds: list[dict]) -> dict:
    """Steps/s of the best round (and the median), the time split of the best round."""
    top = max(rounds, key=lambda r: r["steps"] / r["step"])
    ends = sum(r["ends"] for r in rounds)
    resets = sum(r["reset"] for r in rounds)
    return dict(
        sps=top["steps"] / top["step"],
        median=statistics.median(r["steps"] / r["step"] for r in rounds),
        sps_with_resets=best([r["steps"] / (r["step"] + r["reset"]) for r in rounds]),
        ends=ends, reset_ms=1e3 * resets / ends if ends else float("nan"),
        env_us=1e6 * top["step"] / top["steps"], sim_us=1e6 * top["simulator"] / top["steps"],
        phys_us=1e6 * top["physics"] / top["steps"])


def timer_cost_us() -> float:
    n = 100_000
    t0 = time.perf_counter()
    for _ in range(n):
        time.perf_counter()
    return 1e6 * (time.perf_counter() - t0) / n


def single_env(args) -> None:
    print("\n(a) single env, transport_v0 (mujoco), step-only env steps/s; (c) where a step's time goes")
    loops = None
    rows = []
    configs = [(n, None) for n in (5, 4)] + ([(n, v) for v in WHAT_IFS for n in (5, 4)]
                                             if args.what_if else [])
    for n, variant in configs:
        runners = {}
        for p in protocols():
            env = make_transport(variant, n_robots=n)
            if variant is None:
                loops = (env.sim.loops_per_control, env.sim.steps_per_loop, env.sim.model.opt.timestep,
                         env.params["control_dt"])
            runners[p] = Instrumented(env, p, seed=1)
            runners[p].run(args.warmup)
        results = {p: [] for p in runners}
        for _ in range(args.rounds):  # interleave protocols so load drift hits all of them
            for p in runners:
                results[p].append(runners[p].run(args.steps))
        for p in runners:
            rows.append((n, variant, p, summarize(results[p])))
    print(f"    one env step ({loops[3]:g} s) = {loops[0]} wheel-speed loops x {loops[1]} mj_step of "
          f"{loops[2] * 1e3:g} ms (shipped); {args.rounds} rounds x {args.steps} steps per row, "
          f"interleaved; steps/s of the best "
          f"round (median of rounds); * = what-if")
    print(f"    {'config':18s} {'protocol':10s} {'steps/s':>7s} {'(median)':>8s} {'w/ resets':>9s} "
          f"{'ends':>5s} {'ms/reset':>8s}")
    for n, variant, p, s in rows:
        print(f"    {label(n, variant):18s} {p:10s} {s['sps']:7.0f} "
              f"{'(' + format(s['median'], '.0f') + ')':>8s} "
              f"{s['sps_with_resets']:9.0f} {s['ends']:5d} {s['reset_ms']:8.2f}")
    print(f"\n(c) per env step [us], best round of (a): env.step = mj_step + simulator Python + env Python "
          f"(timer cost {timer_cost_us():.2f} us/call, ~{2 * loops[0] + 2} calls/step)")
    print(f"    {'config':18s} {'protocol':10s} {'env.step':>8s} {'mj_step':>8s} {'sim py':>7s} "
          f"{'env py':>7s} {'env/phys':>8s} {'phys %':>6s}")
    for n, variant, p, s in rows:
        print(f"    {label(n, variant):18s} {p:10s} {s['env_us']:8.0f} {s['phys_us']:8.0f} "
              f"{s['sim_us'] - s['phys_us']:7.0f} {s['env_us'] - s['sim_us']:7.0f} "
              f"{s['env_us'] / s['phys_us']:8.3f} "
              f"{100 * s['phys_us'] / s['env_us']:6.1f}")


# --- (b): vectors on worker processes ----------------------------------------------------

def _make_tracking():
    import gymnasium

    import formation_mj.envs  # noqa: F401  (registers the id in the spawned worker)
    return gymnasium.make(TRACKING_ID)


def _transport_worker(conn, kwargs: dict, protocol: str, seed: int) -> None:
    env = make_transport(**kwargs)
    actions = Actions(env, protocol, seed)
    obs, infos = env.reset(seed=seed)
    actions.reset(obs, infos)
    conn.send("ready")
    while True:
        command = conn.recv()
        if command == "close":
            break
        obs, rewards, _, _, infos = env.step(actions(obs, infos))
        done = not env.agents
        if done:
            obs, infos = env.reset()
            actions.reset(obs, infos)
        conn.send((rewards[env.possible_agents[0]], done))
    conn.close()


_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def cpu_seconds(pids) -> float:
    """User + system CPU time of processes (from /proc; 1/CLK_TCK resolution)."""
    total = 0.0
    for pid in pids:
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / _TICK
        except (OSError, IndexError, ValueError):
            return float("nan")
    return total


def timed_rounds(vec, steps: int) -> dict:
    """One round of ``vec.step_all`` with wall time and the CPU time of main and workers."""
    main0, workers0 = time.process_time(), cpu_seconds(vec.pids)
    t0 = time.perf_counter()
    vec.step_all(steps)
    wall = time.perf_counter() - t0
    return dict(steps=steps * vec.n, wall=wall, main=time.process_time() - main0,
                workers=cpu_seconds(vec.pids) - workers0)


class PipeVec:
    """Lock-step vector of transport_v0 copies, one worker process each."""

    def __init__(self, n_envs: int, kwargs: dict, protocol: str, ctx):
        self.conns, self.procs = [], []
        for i in range(n_envs):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_transport_worker, args=(child, kwargs, protocol, 100 + i), daemon=True)
            proc.start()
            child.close()
            self.conns.append(parent)
            self.procs.append(proc)
        for conn in self.conns:
            conn.recv()
        self.n, self.pids = n_envs, [proc.pid for proc in self.procs]

    def step_all(self, steps: int) -> None:
        for _ in range(steps):
            for conn in self.conns:
                conn.send("step")
            for conn in self.conns:
                conn.recv()

    def close(self) -> None:
        for conn in self.conns:
            conn.send("close")
        for proc in self.procs:
            proc.join(timeout=10)


class AsyncTracking:
    def __init__(self, n_envs: int, seed: int):
        import gymnasium

        self.env = gymnasium.vector.AsyncVectorEnv([_make_tracking] * n_envs, context="spawn")
        self.env.reset(seed=seed)
        self.rng = np.random.default_rng(seed)
        self.n, self.pids = n_envs, [proc.pid for proc in self.env.processes]
        self.actions = self.rng.uniform(-1.0, 1.0, (1000, n_envs, 2)).astype(np.float32)

    def step_all(self, steps: int) -> None:
        actions = self.actions
        for k in range(steps):
            self.env.step(actions[k % len(actions)])

    def close(self) -> None:
        self.env.close()


def single_tracking(steps: int, rounds: int) -> float:
    import gymnasium

    env = gymnasium.make(TRACKING_ID)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    rates = []
    for _ in range(rounds):
        actions = rng.uniform(-1.0, 1.0, (steps, 2)).astype(np.float32)
        t0 = time.perf_counter()
        for k in range(steps):
            _, _, terminated, truncated, _ = env.step(actions[k])
            if terminated or truncated:
                env.reset()
        rates.append(steps / (time.perf_counter() - t0))
    return best(rates)


class TrainingVec:
    """The training adapter `formation_mj.rl.vec_env.ParallelVecEnv` (SB3's VecEnv API): 4
    transport_v0 copies split over ``n_workers`` processes, random actions. Several copies
    per worker average out the step-to-step cost variance that a lock-step vector pays."""

    COPIES = 4

    def __init__(self, n_workers: int, seed: int):
        from formation_mj.rl.training import make_transport_env
        from formation_mj.rl.vec_env import make_parallel_vec_env

        self.env = make_parallel_vec_env(functools.partial(make_transport_env, n_robots=5),
                                         self.COPIES, n_workers=n_workers, seed=seed,
                                         start_method="spawn")
        self.env.reset()
        self.rng = np.random.default_rng(seed)
        self.n = self.COPIES  # env steps per vector step (each copy advances once)
        self.pids = [proc.pid for proc in self.env._processes]
        self.actions = self.rng.uniform(-1.0, 1.0, (200, self.env.num_envs, 2)).astype(np.float32)

    def step_all(self, steps: int) -> None:
        for k in range(steps):
            self.env.step(self.actions[k % len(self.actions)])

    def close(self) -> None:
        self.env.close()


def vectors(args) -> None:
    print("\n(b) vectors of envs on worker processes (spawn), total env steps/s, best of interleaved rounds")
    ctx = mp.get_context("spawn")
    cases = [("Tracking-v0 AsyncVectorEnv, random (resets incl.)",
              lambda k: AsyncTracking(k, seed=0))]
    for p in [p for p in ("random", "controller") if p in protocols()]:
        cases.append((f"transport_v0 N=5 pipe workers, {p} (resets incl.)",
                      functools.partial(lambda k, p: PipeVec(k, {"n_robots": 5}, p, ctx), p=p)))
    print(f"    CPUs idle (not used by other processes) just before (b): {idle_cpus():.2f} of "
          f"{os.cpu_count()} -- 2 workers can only reach 2x with 2 idle CPUs")
    print("    CPU us per env step (main process + workers, all rounds): if 2 workers cost what 1 does, "
          "the ratio is bounded by free cores only")
    print(f"    in-process Tracking-v0 (gymnasium.make, resets incl.), random: "
          f"{single_tracking(args.steps, args.rounds):.0f} steps/s")
    cases.append((f"transport_v0 N=5 training VecEnv, {TrainingVec.COPIES} copies, random",
                  lambda k: TrainingVec(k, seed=0)))
    for name, make in cases:
        vecs = {k: make(k) for k in (1, 2)}
        for vec in vecs.values():
            vec.step_all(args.warmup)
        rounds = {1: [], 2: []}
        for _ in range(args.rounds):
            for k, vec in vecs.items():
                rounds[k].append(timed_rounds(vec, args.steps))
        for vec in vecs.values():
            vec.close()
        rate = {k: best([r["steps"] / r["wall"] for r in rs]) for k, rs in rounds.items()}
        cpu = {}
        for k, rs in rounds.items():
            steps = sum(r["steps"] for r in rs)
            cpu[k] = tuple(1e6 * sum(r[part] for r in rs) / steps for part in ("main", "workers"))
        print(f"    {name:56s} 1 proc {rate[1]:6.0f}  2 procs {rate[2]:6.0f}  ratio {rate[2] / rate[1]:.2f}x "
              f"(target >= 1.8x); CPU us/step 1 proc {cpu[1][0]:.0f}+{cpu[1][1]:.0f}, "
              f"2 procs {cpu[2][0]:.0f}+{cpu[2][1]:.0f}")


# --- (d): VMAS side by side ------------------------------------------------------------

def vmas_side_by_side(args) -> None:
    print("\n(d) VMAS transport vs transport_v0 N=4, control_dt=0.1, one env, CPU, step-only, "
          "best of interleaved rounds")
    try:
        import torch
        with contextlib.redirect_stderr(io.StringIO()):  # vmas imports gym 0.26, which warns on import
            import vmas
    except ImportError:
        print("    vmas not importable: skipped (pip install vmas into the venv to run it)")
        return
    env = vmas.make_env("transport", num_envs=1, device="cpu", continuous_actions=True, seed=0, n_agents=4)
    env.reset()
    world = env.world
    print(f"    VMAS {getattr(vmas, '__version__', '?')}, torch {torch.__version__} "
          f"({torch.get_num_threads()} threads), dt {world.dt:g} s, substeps {world._substeps}, "
          f"{env.n_agents} agents, max_steps {env.max_steps}")

    def vmas_round(mode: str) -> dict:
        """mode: 'random' (pre-drawn), 'zero', or 'sampled' (get_random_action timed too)."""
        actions = [[(torch.zeros_like(a) if mode == "zero" else a)
                    for a in (env.get_random_action(ag) for ag in env.agents)]
                   for _ in range(args.steps)]
        step_time, ends = 0.0, 0
        for k in range(args.steps):
            t0 = time.perf_counter()
            if mode == "sampled":
                actions[k] = [env.get_random_action(ag) for ag in env.agents]
            _, _, dones, _ = env.step(actions[k])
            step_time += time.perf_counter() - t0
            if bool(dones.any()):
                ends += 1
                env.reset()
        return dict(steps=args.steps, step=step_time, ends=ends)

    ours = {}
    for variant in (None, *WHAT_IFS) if args.what_if else (None,):
        for p in protocols():
            runner = Instrumented(make_transport(variant, n_robots=4, control_dt=0.1), p, seed=2)
            runner.run(args.warmup)
            ours[(p, variant)] = runner
    vmas_modes = {"random": "random actions, pre-drawn", "zero": "zero actions",
                  "sampled": "random, get_random_action timed"}
    vmas_round("random")
    results = {**{m: [] for m in vmas_modes}, **{key: [] for key in ours}}
    for _ in range(args.rounds):  # interleaved: VMAS, ours, VMAS, ...
        for mode in vmas_modes:
            results[mode].append(vmas_round(mode))
            if mode == "random":
                for key, runner in ours.items():
                    results[key].append(runner.run(args.steps))
    sps = {key: best([r["steps"] / r["step"] for r in rs]) for key, rs in results.items()}
    base = sps["random"]
    for mode, text in vmas_modes.items():
        print(f"    {'VMAS transport, ' + text:50s} {sps[mode]:6.0f} steps/s")
    for (p, variant) in ours:
        name = f"transport_v0 N=4, {p}" + (f", {variant}*" if variant else "")
        ends = sum(r["ends"] for r in results[(p, variant)])
        print(f"    {name:50s} {sps[(p, variant)]:6.0f} steps/s  {sps[(p, variant)] / base:.2f}x VMAS random"
              f" (target >= 1.5x; {ends} episode ends)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and rounds")
    parser.add_argument("--what-if", action="store_true",
                        help="add rows with the contact Jacobian forced sparse on the instance")
    parser.add_argument("--only", choices=("a", "b", "d"), help="run one section ((c) comes with (a))")
    args = parser.parse_args()
    args.steps, args.rounds, args.warmup = (150, 2, 20) if args.quick else (300, 5, 50)
    print(f"formation_mj env speed: Python {platform.python_version()}, mujoco {mujoco.__version__}, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start")
    start = time.perf_counter()
    if args.only in (None, "a"):
        single_env(args)
    if args.only in (None, "b"):
        vectors(args)
    if args.only in (None, "d"):
        vmas_side_by_side(args)
    print(f"\nload average {os.getloadavg()[0]:.2f} at end; {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
