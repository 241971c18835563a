"""How the batched env scales with threads against processes stepping the same physics
(issue 22, item 3; prints figures with their target, asserts nothing about time).

All on the ``transport_v0`` scene (5 Burgers and the box, the envs' 10 ms physics, 0.1 s
control step, so one control step is one ``mj_step(model, data, 10)`` per copy), every
contestant driven by the same pre-drawn random actions (uniform in [-1, 1]², the same
array for every contestant; copy b gets the same rows wherever it runs), in one run:

(a) the batched env, ``transport_v0.vector_env(num_envs=32)``, its rounds alternating
    ``batch.threads`` 1 and 2 (the same copies, the same memory): env-steps/s and the
    speed-up;
(b) the same physics with plain ``mj_step``: one process of 32 copies against two of 16
    each (``multiprocessing``, spawn, the workers started before timing; every control step
    ends at a barrier that the main process and all workers pass, the lock step a
    multi-process batch would need). A worker writes its copies' ctrl with the batch's own
    vectorised ramp, then steps each copy; a copy's state is put back to its start every 70
    steps (about the random episodes' length) so the robots keep colliding;
(c) the physics alone in the batch's own thread pool (``_step_share`` over the shares, no
    env work, the ctrl written before the timer starts), 1 against 2 threads, and the
    batch's whole ``step`` (commands, physics, checks: everything but the env);

Target line: the batched env's two-thread speed-up ≥ 0.9 × the two-process speed-up,
met/NOT met, per run. Every contestant lives in its own worker process and only one of
them runs at a time; their rounds alternate, and each figure is the best round (other
processes on a shared machine only ever slow a round down), the range over rounds beside.

Then the **profile** of the batched env at 2 threads (and 1) from the batch's own
``timeline`` stamps (`ThreadedMujocoBatch.timeline`): per env step, the main thread's time
outside the physics (the env before and after ``batch.step``, the batch's serial set-up
and checks), the submit latency (physics submitted → the first share starts), the
imbalance of the shares, and the hand-off (the last share ends → the main thread runs
again); and Amdahl's bound that the serial part puts on the speed-up.

Then a **table for bigger machines**: workers 1–16 × copies per worker 8–64, measured
where this machine allows (1 and 2 workers, 16 and 32 copies per worker from the runs
above), the rest a projection from the measured per-copy physics time and serial time per
copy (Amdahl, perfect physics scaling across cores: an upper bound), labelled as such.

``--baseline DIR`` adds (a) from another checkout (e.g. ``git archive`` of the parent
commit) in its own worker process, its rounds interleaved with this checkout's: the
before/after of a change to the batch. ``--runs K`` repeats the whole comparison K times.

Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/batch_scaling.py [--quick] [--runs K]
[--baseline DIR]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
COPIES = 32
EPISODE = 70  # control steps after which (b) and (c) put a copy back to its start
HORIZON = 200  # pre-drawn action rows, reused cyclically
TARGET = 0.9


def fixed_actions(n_agents: int) -> np.ndarray:
    """[HORIZON, COPIES, N, 2] the random-but-fixed actions every contestant gets."""
    return np.random.default_rng(0).uniform(-1, 1, (HORIZON, COPIES, n_agents, 2)).astype(np.float32)


# --- the contestants, each in its own process ------------------------------------------------
class EnvRounds:
    """(a): the batched env of 32 copies; ``run(threads, steps)`` times ``steps`` env steps."""

    def __init__(self):
        from formation_mj.envs import transport_v0

        self.env = transport_v0.vector_env(num_envs=COPIES)
        self.env.reset(seed=list(range(COPIES)))
        self.actions = fixed_actions(self.env.n_agents)
        self.k = 0

    def run(self, threads: int, steps: int, profile: bool = False) -> Any:
        env = self.env
        env.batch.threads = threads
        env.batch.timeline = [] if profile else None
        marks = []
        clock = time.perf_counter
        start = clock()
        for _ in range(steps):
            before = clock()
            env.step(self.actions[self.k % HORIZON])
            marks.append((before, clock()))
            self.k += 1
        seconds = clock() - start
        if not profile:
            return seconds
        timeline, env.batch.timeline = env.batch.timeline, None
        return seconds, marks, timeline


class Copies:
    """The copies ``ids`` of the scene with their commands; ``step(k)`` writes step k's ctrl."""

    def __init__(self, ids: list[int], threads: int = 1):
        import mujoco

        from formation_mj.envs import transport_v0

        self.mujoco = mujoco
        self.env = transport_v0.vector_env(num_envs=len(ids), threads=threads)
        self.env.reset(seed=ids)
        self.batch = batch = self.env.batch
        self.sims = batch.sims
        self.chosen = np.arange(len(ids))
        self.limits = self.env.task.limits
        self.actions = fixed_actions(self.env.n_agents)[:, ids]
        self.spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        size = mujoco.mj_stateSize(self.sims[0].model, self.spec)
        self.start = np.empty((len(ids), size))
        for b, sim in enumerate(self.sims):
            mujoco.mj_getState(sim.model, sim.data, self.start[b], self.spec)
        self.k = 0

    def command(self) -> None:
        """Step k's ctrl into every copy (the batch's vectorised ramp); every EPISODE steps the
        copies go back to their start first."""
        if self.k and self.k % EPISODE == 0:
            for b, sim in enumerate(self.sims):
                self.mujoco.mj_setState(sim.model, sim.data, self.start[b], self.spec)
        self.batch._state = None
        self.batch._begin(self.sims, self.chosen, self.actions[self.k % HORIZON] * self.limits, "unicycle")
        self.k += 1


class ProcessRounds(Copies):
    """(b): plain ``mj_step`` on this process's copies, every step ending at ``barrier``."""

    def __init__(self, ids: list[int], barrier):
        super().__init__(ids)
        self.barrier = barrier

    def run(self, steps: int) -> float:
        mj_step, nstep = self.mujoco.mj_step, self.batch.nstep
        physics = 0.0
        clock = time.perf_counter
        for _ in range(steps):
            self.command()
            start = clock()
            for sim in self.sims:
                mj_step(sim.model, sim.data, nstep)
            physics += clock() - start
            self.barrier.wait()
        return physics


class PoolRounds(Copies):
    """(c): the batch's own thread pool stepping the copies (``kind`` "physics": its shares
    alone; "batch": the batch's whole ``step``)."""

    def __init__(self):
        super().__init__(list(range(COPIES)), threads=2)

    def run(self, kind: str, threads: int, steps: int) -> float:
        batch = self.batch
        batch.threads = threads
        total = 0.0
        clock = time.perf_counter
        for _ in range(steps):
            if kind == "batch":
                if self.k and self.k % EPISODE == 0:
                    for b, sim in enumerate(self.sims):
                        self.mujoco.mj_setState(sim.model, sim.data, self.start[b], self.spec)
                commands = self.actions[self.k % HORIZON] * self.limits
                self.k += 1
                start = clock()
                batch.step(commands)
                total += clock() - start
                continue
            self.command()
            qpos, qvel = batch._gathered()
            batch._buffers = (qpos.copy(), qvel.copy())
            work = list(zip(range(COPIES), self.sims))
            start = clock()
            if threads == 1:
                batch._step_share(work)
            else:
                physics_threads(batch, work)
            total += clock() - start
            batch._state, batch._buffers = batch._buffers, None
        return total


def physics_threads(batch, work) -> None:
    """The copies ``work`` on the batch's own 2 threads, as its ``step`` does: ``_run_shares``
    where it has it, else (a checkout before it) two halves on its ThreadPoolExecutor."""
    run = getattr(batch, "_run_shares", None)
    if run is not None:
        run(work)
        return
    shares = [work[:COPIES // 2], work[COPIES // 2:]]
    if batch._pool is None:
        from concurrent.futures import ThreadPoolExecutor

        batch._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="mj_step")
    list(batch._pool.map(batch._step_share, shares))


def serve(tree: str, kind: str, args: tuple, conn, barrier=None) -> None:
    """A worker process: ``tree``'s package, the contestant ``kind``; answers (method, args)
    messages with the method's result until it gets None."""
    sys.path.insert(0, tree)
    import formation_mj

    if not formation_mj.__file__.startswith(tree):
        conn.send(("error", f"imported {formation_mj.__file__}, not {tree}"))
        return
    contestant: Any
    if kind == "env":
        contestant = EnvRounds()
    elif kind == "process":
        contestant = ProcessRounds(*args, barrier)
    else:
        contestant = PoolRounds()
    conn.send(("ready", formation_mj.__file__))
    while True:
        message = conn.recv()
        if message is None:
            return
        method, margs = message
        conn.send(getattr(contestant, method)(*margs))


class Worker:
    def __init__(self, kind: str, args: tuple = (), tree: Path = ROOT, barrier=None):
        ctx = mp.get_context("spawn")
        self.conn, theirs = ctx.Pipe()
        self.proc = ctx.Process(target=serve, args=(str(tree), kind, args, theirs, barrier), daemon=True)
        self.proc.start()

    def ready(self) -> None:
        status, detail = self.conn.recv()
        if status != "ready":
            raise RuntimeError(detail)

    def call(self, method: str, *args) -> Any:
        self.conn.send((method, args))
        return self.conn.recv()

    def close(self) -> None:
        self.conn.send(None)
        self.proc.join()


class ProcessGroup:
    """(b): ``n`` processes sharing the 32 copies, lock-stepped by one barrier with the main
    process."""

    def __init__(self, n: int):
        ctx = mp.get_context("spawn")
        self.barrier = ctx.Barrier(n + 1)
        shares = np.array_split(np.arange(COPIES), n)
        self.workers = [Worker("process", ([int(b) for b in share],), barrier=self.barrier)
                        for share in shares]

    def ready(self) -> None:
        for w in self.workers:
            w.ready()

    def run(self, steps: int) -> tuple[float, float]:
        start = time.perf_counter()
        for w in self.workers:
            w.conn.send(("run", (steps,)))
        for _ in range(steps):
            self.barrier.wait()
        seconds = time.perf_counter() - start
        physics = max(w.conn.recv() for w in self.workers)
        return seconds, physics

    def close(self) -> None:
        for w in self.workers:
            w.close()


# --- one comparison ----------------------------------------------------------------------------
def compare(steps: int, rounds: int, baseline: Path | None) -> dict[str, list[float]]:
    """Every contestant's seconds per step, round by round (rounds interleaved)."""
    envs = {"this": Worker("env")}
    if baseline is not None:
        envs["baseline"] = Worker("env", tree=baseline)
    groups = {1: ProcessGroup(1), 2: ProcessGroup(2)}
    pool = Worker("pool")
    for w in [*envs.values(), pool]:
        w.ready()
    for g in groups.values():
        g.ready()
    cases: dict[str, Any] = {}
    for name, w in envs.items():
        for n in (1, 2):
            cases[f"env {name} {n}"] = (lambda w=w, n=n: w.call("run", n, steps))
    for n, g in groups.items():
        cases[f"process {n}"] = (lambda g=g: g.run(steps)[0])
    for kind in ("physics", "batch"):
        for n in (1, 2):
            cases[f"pool {kind} {n}"] = (lambda kind=kind, n=n: pool.call("run", kind, n, steps))
    for run in cases.values():  # warm-up: the caches, the pools' threads
        run()
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(rounds):
        for name, run in cases.items():
            times[name].append(run() / steps)
    for w in [*envs.values(), pool]:
        w.close()
    for g in groups.values():
        g.close()
    return times


def profile(steps: int) -> dict[int, dict[str, float]]:
    """Per env step [s], median over the steps, of the parts of the batched env's step."""
    w = Worker("env")
    w.ready()
    w.call("run", 2, steps)
    out = {}
    for threads in (1, 2):
        _, marks, timeline = w.call("run", threads, steps, True)
        step_rows = [row for row in timeline if row[0] == "step"]
        share_rows = [row for row in timeline if row[0] == "share"]
        parts: dict[str, list[float]] = {key: [] for key in (
            "env step", "env outside batch.step", "batch serial", "submit latency", "physics (shares)",
            "imbalance", "hand-off", "physics window")}
        k = 0
        for (before, after), (_, enter, submitted, returned, leave) in zip(marks, step_rows):
            shares = share_rows[k:k + threads]
            k += threads
            first = min(s[1] for s in shares)
            last = max(s[2] for s in shares)
            parts["env step"].append(after - before)
            parts["env outside batch.step"].append((after - before) - (leave - enter))
            parts["batch serial"].append((submitted - enter) + (leave - returned))
            parts["physics window"].append(returned - submitted)
            parts["submit latency"].append(first - submitted)
            parts["physics (shares)"].append(statistics.mean(s[2] - s[1] for s in shares))
            parts["imbalance"].append(last - min(s[2] for s in shares))
            parts["hand-off"].append(returned - last)
        out[threads] = {key: statistics.median(v) for key, v in parts.items()}
    w.close()
    return out


def best(values: list[float]) -> float:
    return min(values)


def rng(values: list[float]) -> str:
    return f"{min(values):.2f}–{max(values):.2f}"


def report(times: dict[str, list[float]], run: int) -> dict[str, float]:
    env1, env2 = best(times["env this 1"]), best(times["env this 2"])
    p1, p2 = best(times["process 1"]), best(times["process 2"])
    speed_env = env1 / env2
    speed_proc = p1 / p2
    # round-by-round ratios (each round's 1 and 2 were measured back to back)
    env_rounds = [a / b for a, b in zip(times["env this 1"], times["env this 2"])]
    proc_rounds = [a / b for a, b in zip(times["process 1"], times["process 2"])]
    print(f"\nrun {run} (load {os.getloadavg()[0]:.2f}); best round, the range of the rounds' own "
          "ratios beside")
    print(f"  (a) batched env, 32 copies: 1 thread {COPIES / env1:5.0f} env-steps/s "
          f"({1 / env1:5.1f} batch steps/s), 2 threads {COPIES / env2:5.0f}: {speed_env:.2f}× "
          f"(rounds {rng(env_rounds)})")
    if "env baseline 1" in times:
        b1, b2 = best(times["env baseline 1"]), best(times["env baseline 2"])
        print(f"      baseline checkout:          1 thread {COPIES / b1:5.0f} env-steps/s, 2 threads "
              f"{COPIES / b2:5.0f}: {b1 / b2:.2f}×; this/baseline step time: 1 thread {env1 / b1:.3f}, "
              f"2 threads {env2 / b2:.3f}")
        for n in (1, 2):
            paired = [a / b for a, b in zip(times[f"env this {n}"], times[f"env baseline {n}"])]
            print(f"      this/baseline, {n} thread{'s' if n > 1 else ' '}, round by round: median "
                  f"{statistics.median(paired):.3f}, range {min(paired):.3f}–{max(paired):.3f}")
    print(f"  (b) plain mj_step, 1 process × 32 copies {COPIES / p1:5.0f} env-steps/s, 2 processes × 16 "
          f"{COPIES / p2:5.0f}: {speed_proc:.2f}× (rounds {rng(proc_rounds)})")
    for kind, label in (("physics", "the physics alone (shares)"), ("batch", "batch.step (no env)       ")):
        t1, t2 = best(times[f"pool {kind} 1"]), best(times[f"pool {kind} 2"])
        print(f"  (c) {label} in the batch's pool: 1 thread {t1 * 1e3:5.1f} ms, "
              f"2 threads {t2 * 1e3:5.1f} ms: {t1 / t2:.2f}×")
    ratio = speed_env / speed_proc
    print(f"  target: batched env's 2-thread speed-up / 2-process speed-up = {speed_env:.2f} / "
          f"{speed_proc:.2f} = {ratio:.2f} (≥ {TARGET}: {'met' if ratio >= TARGET else 'NOT met'})")
    return {"env1": env1, "env2": env2, "p1": p1, "p2": p2, "speed_env": speed_env, "speed_proc": speed_proc,
            "ratio": ratio, "phys1": best(times["pool physics 1"]), "phys2": best(times["pool physics 2"])}


def print_profile(prof: dict[int, dict[str, float]]) -> dict[str, float]:
    print("\nprofile of the batched env's step (32 copies; median over the steps, µs per env step):")
    keys = ["env step", "env outside batch.step", "batch serial", "physics window", "submit latency",
            "physics (shares)", "imbalance", "hand-off"]
    print(f"    {'part':28s} {'1 thread':>10s} {'2 threads':>10s}")
    for key in keys:
        print(f"    {key:28s} {prof[1][key] * 1e6:10.0f} {prof[2][key] * 1e6:10.0f}")
    serial1 = prof[1]["env step"] - prof[1]["physics window"]
    serial2 = prof[2]["env step"] - prof[2]["physics window"]
    phys1, window2 = prof[1]["physics window"], prof[2]["physics window"]
    f = serial1 / prof[1]["env step"]
    amdahl = 1 / (f + (1 - f) / 2)
    print(f"    main thread outside the physics: {serial1 * 1e6:.0f} µs (1 thread), {serial2 * 1e6:.0f} µs "
          f"(2 threads); serial fraction f = {f:.3f}")
    print(f"    Amdahl with perfect physics scaling: 1 / (f + (1 − f)/2) = {amdahl:.2f}×; with the physics "
          f"window measured at 2 threads ({phys1 / window2:.2f}× faster): "
          f"{prof[1]['env step'] / (serial1 + window2):.2f}×; measured "
          f"{prof[1]['env step'] / prof[2]['env step']:.2f}×")
    sync = prof[2]["submit latency"] + prof[2]["hand-off"]
    return {"serial_per_copy": serial1 / COPIES, "physics_per_copy": phys1 / COPIES, "sync": sync}


def projection(per_copy: float, serial_per_copy: float, sync: float,
               measured: dict[tuple[int, int], float]) -> None:
    """Env-steps/s for workers × copies per worker: measured cells from this machine, the
    rest Amdahl's projection (the physics divided over the workers, the serial part not,
    plus the measured hand-off per step when there are several workers)."""
    print("\nfor bigger machines: batched env, env-steps/s (one copy stepped once) by workers × copies per "
          "worker;\n  m = measured here (best round), p = PROJECTION: step time = copies × serial + copies "
          "per worker × physics + sync,\n  with the measured per-copy serial "
          f"{serial_per_copy * 1e6:.0f} µs, physics {per_copy * 1e6:.0f} µs and sync (submit + hand-off, "
          f"2 workers) {sync * 1e6:.0f} µs\n  (one free core per worker, no memory-bandwidth or frequency "
          "limit: an upper bound)")
    per_worker = (8, 16, 32, 64)
    print("    workers" + "".join(f"{c:>11d}/worker" for c in per_worker))
    for workers in (1, 2, 4, 8, 16):
        cells = []
        for c in per_worker:
            copies = workers * c
            if (workers, c) in measured:
                cells.append(f"{measured[(workers, c)]:>16.0f} m")
            else:
                t = copies * serial_per_copy + c * per_copy + (sync if workers > 1 else 0.0)
                cells.append(f"{copies / t:>16.0f} p")
        print(f"    {workers:7d}" + "".join(cells))
    print(f"    the serial part caps any number of workers at {1 / serial_per_copy:.0f} env-steps/s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--baseline", metavar="DIR", type=Path,
                        help="another checkout's batched env, interleaved")
    args = parser.parse_args()
    steps, rounds = (10, 3) if args.quick else (20, 5)
    import mujoco

    print(f"formation_mj batch scaling: Python {platform.python_version()}, mujoco {mujoco.__version__}, "
          f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; {COPIES} copies of transport_v0, "
          f"{steps} control steps a round, {rounds} rounds")
    results = []
    for run in range(1, args.runs + 1):
        results.append(report(compare(steps, rounds, args.baseline), run))
    ratios = [r["ratio"] for r in results]
    print(f"\ntarget ≥ {TARGET} in every run: {'met' if min(ratios) >= TARGET else 'NOT met'} "
          f"(ratios {', '.join(f'{r:.2f}' for r in ratios)})")
    prof = print_profile(profile(3 * steps))
    last = results[-1]
    measured = {(1, 32): COPIES / last["env1"], (2, 16): COPIES / last["env2"]}
    projection(prof["physics_per_copy"], prof["serial_per_copy"], prof["sync"], measured)
    print(f"\nload average {os.getloadavg()[0]:.2f} at end")


if __name__ == "__main__":
    main()
