"""Speed of the batched kinematic twin against VMAS ``transport`` on CPU (prints figures; asserts
nothing about time).

The figure is env-steps/s: copy-steps per second (B copies advanced one control step count B),
at B = 1, 32, 1024, 4096 copies, 0.1 s control step on both sides (VMAS transport's default
dt, 1 substep). Cases, all alive together for one B and measured in interleaved rounds (VMAS,
then each of ours, again and again), in one process:

- ``twin N=4 / N=5, random``: `BatchedKinematicSimulator` with 4 or 5 Burgers per copy
  stepped with pre-drawn random unicycle commands (v in ±0.22 m/s, ω in ±2.84 rad/s, a
  cycle of 16 [B, N, 2] arrays made before timing); only ``step`` is timed: the integrator,
  the divergence check and the command checks.
- ``twin N=4 / N=5, env loop``: the twin inside a thin env-like loop, all of it timed, as a
  policy and a batched env would run it: read the poses, compute per copy moving targets
  (the formation's slots on a circle, a phase per copy) and a proportional law toward them
  in each robot's frame (v = k_v e_x, ω = k_ω atan2(e_y, e_x), clipped to the Burger's
  limits), step, read velocities and contacts for observations and a reward, and reset the
  copies whose episode ended (random lengths of 150–250 steps, so a few copies reset on most
  steps) — numpy over all copies, no Python loop over copies.
- ``VMAS transport``: ``vmas.make_env("transport", num_envs=B, device="cpu",
  continuous_actions=True, seed=0)`` (4 holonomic agents pushing a box), stepped with actions
  from VMAS's own ``get_random_action`` drawn before timing (a cycle of 16), as
  ``benchmarks/env_speed.py`` (d) measures it for one env; only ``env.step`` is timed; copies
  whose episode is done are reset with ``reset_at`` outside the timed region (rare with
  random actions). VMAS is measured twice, with torch's default thread count (one per CPU)
  and with one thread (``--torch-threads`` to choose): on a loaded 2-core machine one thread
  was up to 2.5x faster at 1,024 envs; ratios are against the faster of the two.

Each case's steps per round are sized from its warm-up so that a round lasts about
``--round-s`` seconds. Every figure is the best of the rounds (the median beside it): on a
shared machine other processes only slow a round down, and interleaving makes a change of
load hit all cases. VMAS is not a dependency of formation_mj: without it the script prints
that, measures the twin alone and exits 0 (``.venv/bin/pip install --no-deps vmas gym
gym-notices six`` keeps the installed torch).

Run: ``.venv/bin/python benchmarks/batched_kinematic_speed.py`` (``--quick`` for fewer and
shorter rounds; ``--sizes 1 32`` for some B only).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import os
import platform
import statistics
import time

import numpy as np

from formation_mj.physics.batched_kinematic import BatchedKinematicSimulator
from formation_mj.physics.robots import ROBOTS
from formation_mj.physics.world import RobotPlacement

SIZES = (1, 32, 1024, 4096)
DT = 0.1  # VMAS transport's step
BURGER = ROBOTS["burger"]
V_MAX, OMEGA_MAX = BURGER.v_max, BURGER.omega_max
CYCLE = 16  # pre-drawn command arrays, used in turn
TARGET = "batched kinematic twin at 1,024 copies ≥ VMAS transport at num_envs=1024 on CPU (aim 3×)"


def formation(n_robots: int) -> np.ndarray:
    """[N, 2] slots of a regular polygon of radius 0.6 m (robots 0.7 m apart or more)."""
    angle = 2.0 * math.pi * np.arange(n_robots) / n_robots
    return 0.6 * np.column_stack([np.cos(angle), np.sin(angle)])


def make_twin(n_envs: int, n_robots: int) -> BatchedKinematicSimulator:
    slots = formation(n_robots)
    placements = [RobotPlacement(BURGER, float(x), float(y), 0.0) for x, y in slots]
    return BatchedKinematicSimulator(placements, DT, n_envs)


class TwinRandom:
    """The twin's ``step`` alone, with pre-drawn random unicycle commands."""

    def __init__(self, n_envs: int, n_robots: int, seed: int = 0):
        self.sim = make_twin(n_envs, n_robots)
        rng = np.random.default_rng(seed)
        self.commands = rng.uniform(-1.0, 1.0, (CYCLE, n_envs, n_robots, 2)) * [V_MAX, OMEGA_MAX]
        self.k = 0

    def run(self, steps: int) -> float:
        """Seconds of ``steps`` control steps (step calls only; nothing else is in the loop)."""
        sim, commands = self.sim, self.commands
        k = self.k
        t0 = time.perf_counter()
        for _ in range(steps):
            sim.step(commands[k % CYCLE])
            k += 1
        elapsed = time.perf_counter() - t0
        self.k = k
        return elapsed


class TwinEnvLoop:
    """The twin in an env-like loop: targets, a proportional law, step, observations,
    reward, per-copy episode ends and resets; all numpy over the B copies."""

    K_V, K_OMEGA = 1.0, 2.0  # [1/s], [1/s]
    TARGET_RADIUS, TARGET_RATE = 2.0, 0.1  # the formation's centre goes round a 2 m circle at 0.1 rad/s

    def __init__(self, n_envs: int, n_robots: int, seed: int = 0):
        self.sim = make_twin(n_envs, n_robots)
        self.rng = np.random.default_rng(seed)
        self.slots = formation(n_robots)[None]  # [1, N, 2]
        self.phase = self.rng.uniform(0.0, 2.0 * math.pi, (n_envs, 1))
        self.length = self.rng.integers(150, 251, n_envs) * DT  # episode lengths [s]
        self.centre0 = self.TARGET_RADIUS * np.stack([np.cos(self.phase), np.sin(self.phase)],
                                                     axis=-1)  # [B, 1, 2]
        self.n_envs = n_envs
        self.resets = 0
        self.reward = np.zeros(n_envs)
        self.poses = self.sim.robot_poses()
        self.start = self.poses[0].copy()  # every copy's initial poses [N, 3]

    def targets(self, t: np.ndarray) -> np.ndarray:
        """[B, N, 2] where each copy's robots should be at times ``t`` [B] (slots about a
        centre moving on a circle, started where the copy's robots start)."""
        angle = self.phase + self.TARGET_RATE * t[:, None]  # [B, 1]
        centre = self.TARGET_RADIUS * np.stack([np.cos(angle), np.sin(angle)], axis=-1) - self.centre0
        return centre + self.slots

    def policy(self, poses: np.ndarray, t: np.ndarray) -> np.ndarray:
        """[B, N, 2] (v, ω): proportional law toward the targets in each robot's frame."""
        error = self.targets(t) - poses[..., :2]
        c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
        ex = c * error[..., 0] + s * error[..., 1]
        ey = c * error[..., 1] - s * error[..., 0]
        cmd = np.empty(poses.shape[:-1] + (2,))
        np.clip(self.K_V * ex, -V_MAX, V_MAX, out=cmd[..., 0])
        np.clip(self.K_OMEGA * np.arctan2(ey, ex), -OMEGA_MAX, OMEGA_MAX, out=cmd[..., 1])
        return cmd

    def run(self, steps: int) -> float:
        sim = self.sim
        poses = self.poses  # the observation the last step (or the construction) left
        t0 = time.perf_counter()
        for _ in range(steps):
            cmd = self.policy(poses, sim.times())
            diverged = sim.step(cmd)
            poses = sim.robot_poses()
            obs = np.concatenate([poses, sim.body_velocities()], axis=-1)  # noqa: F841 (a policy's input)
            error = self.targets(sim.times()) - poses[..., :2]
            self.reward = -np.sqrt((error * error).sum(axis=-1)).mean(axis=1)
            done = (sim.times() >= self.length) | sim.robot_contacts().any(axis=1)
            if diverged.count(None) != self.n_envs:
                done |= np.array([d is not None for d in diverged])
            if done.any():  # autoreset: those copies start again, their observation with them
                ids = np.flatnonzero(done)
                sim.reset(ids)
                poses[ids] = self.start
                self.resets += ids.size
        self.poses = poses
        return time.perf_counter() - t0


class VmasTransport:
    """VMAS transport at ``num_envs`` copies, stepped with torch on ``threads`` threads."""

    def __init__(self, vmas, torch, n_envs: int, threads: int, seed: int = 0):
        self.torch, self.threads = torch, threads
        torch.set_num_threads(threads)
        self.env = vmas.make_env("transport", num_envs=n_envs, device="cpu", continuous_actions=True,
                                 seed=seed)
        self.env.reset()
        self.actions = [[self.env.get_random_action(agent) for agent in self.env.agents]
                        for _ in range(CYCLE)]
        self.k = 0
        self.ends = 0

    def run(self, steps: int) -> float:
        env, actions = self.env, self.actions
        self.torch.set_num_threads(self.threads)
        elapsed = 0.0
        for _ in range(steps):
            t0 = time.perf_counter()
            _, _, dones, _ = env.step(actions[self.k % CYCLE])
            elapsed += time.perf_counter() - t0
            self.k += 1
            if bool(dones.any()):
                for index in dones.nonzero().flatten().tolist():
                    env.reset_at(index)
                    self.ends += 1
        return elapsed


def import_vmas():
    try:
        import torch
        with contextlib.redirect_stderr(io.StringIO()):  # vmas imports gym 0.26, which warns on import
            import vmas
    except ImportError:
        return None, None
    return vmas, torch


def measure(cases: dict, n_envs: int, rounds: int, round_s: float) -> dict:
    """name -> (best, median) env-steps/s over interleaved rounds."""
    steps = {}
    for name, case in cases.items():
        case.run(2)  # warm-up (first-call allocations)
        probe = 3
        while True:
            elapsed = case.run(probe)
            if elapsed > 0.05 or probe >= 1000:
                break
            probe *= 4
        steps[name] = max(3, min(20000, int(round_s * probe / elapsed)))
    rates = {name: [] for name in cases}
    for _ in range(rounds):
        for name, case in cases.items():  # VMAS first, then ours, every round
            rates[name].append(steps[name] * n_envs / case.run(steps[name]))
    return {name: (max(r), statistics.median(r)) for name, r in rates.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 rounds of 0.1 s")
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="numbers of copies B")
    parser.add_argument("--rounds", type=int, default=None)
    parser.add_argument("--round-s", type=float, default=None, help="seconds per case and round")
    parser.add_argument("--torch-threads", type=int, nargs="+", default=None,
                        help="torch thread counts VMAS is measured with (default: torch's own and 1)")
    args = parser.parse_args()
    rounds = args.rounds or (3 if args.quick else 5)
    round_s = args.round_s or (0.1 if args.quick else 0.25)
    vmas, torch = import_vmas()
    print(f"batched kinematic twin vs VMAS transport: Python {platform.python_version()}, "
          f"numpy {np.__version__}, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start; control step {DT:g} s; "
          f"best of {rounds} interleaved rounds of ~{round_s:g} s per case (median in parentheses)")
    threads: list[int] = []
    if vmas is None:
        print("VMAS is not installed (it is not a dependency of formation_mj): the comparison is skipped and "
              "the twin is measured alone. Install it with "
              "`.venv/bin/pip install --no-deps vmas gym gym-notices six` "
              "to compare.")
    else:
        threads = args.torch_threads or sorted({torch.get_num_threads(), 1}, reverse=True)
        print(f"VMAS {getattr(vmas, '__version__', '?')}, torch {torch.__version__}, measured with "
              f"{' and '.join(str(k) for k in threads)} torch thread(s); "
              "ratios are against the faster VMAS row")
    start = time.perf_counter()
    results = {}  # B -> (the best VMAS rate, our rates)
    for n_envs in args.sizes:
        cases = {}
        for k in threads:
            cases[f"VMAS transport, {k} thread(s)"] = VmasTransport(vmas, torch, n_envs, k)
        for n in (4, 5):
            cases[f"twin N={n}, random"] = TwinRandom(n_envs, n)
        for n in (4, 5):
            cases[f"twin N={n}, env loop"] = TwinEnvLoop(n_envs, n)
        rates = measure(cases, n_envs, rounds, round_s)
        vmas_rate = max((top for name, (top, _) in rates.items() if name.startswith("VMAS")), default=None)
        results[n_envs] = (vmas_rate, rates)
        print(f"\nB = {n_envs:,} copies (env-steps/s = copy-steps/s)")
        for name, (top, median) in rates.items():
            extra = f"  {top / vmas_rate:7.1f}x VMAS" if vmas_rate and not name.startswith("VMAS") else ""
            print(f"    {name:28s} {top:14,.0f} ({median:,.0f}){extra}")
        resets = sum(c.resets for c in cases.values() if isinstance(c, TwinEnvLoop))
        ends = sum(c.ends for c in cases.values() if isinstance(c, VmasTransport))
        print(f"    (episode resets in the env loops: {resets:,}; VMAS episodes done: {ends:,})")
        del cases
    print(f"\ntarget: {TARGET}")
    if 1024 in results and results[1024][0]:
        vmas_rate, rates = results[1024]
        for name in ("twin N=4, random", "twin N=4, env loop"):
            ratio = rates[name][0] / vmas_rate
            verdict = ("met, 3x aim met" if ratio >= 3.0
                       else ("met, below the 3x aim" if ratio >= 1.0 else "NOT met"))
            print(f"    {name:28s} {rates[name][0]:,.0f} vs VMAS {vmas_rate:,.0f} env-steps/s: "
                  f"ratio {ratio:.1f}x ({verdict})")
    elif vmas is None:
        print("    not checked: VMAS is not installed")
    else:
        print("    not checked: B = 1024 was not measured")
    print(f"\nload average {os.getloadavg()[0]:.2f} at end; {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
