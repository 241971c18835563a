"""What a single env step costs beyond the physics it contains, beside Gymnasium's ``Ant-v5``
(prints figures with their targets; asserts nothing about time).

For each env, in interleaved rounds in one process, ``env.step`` is timed and so is the
``mujoco.mj_step`` inside it (the backends, ours and Gymnasium's, look ``mj_step`` up on the
module at every call, so a timer put there sees the very calls of the timed steps; its own
cost is printed). Per step this gives

- the **Python** of a step: ``env.step`` time minus its ``mj_step`` time — checks,
  observations, rewards, infos, the simulator's set-up of the control step and its
  plausibility check; target ≤ 300 µs for five robots (``transport_v0``'s default);
- **env step / its mj_step**: target ≤ 1.2 and below Gymnasium ``Ant-v5``'s (made by
  ``gymnasium.make``, its wrappers included; its ``mj_rnePostConstraint`` after the physics
  counts as env time, as our simulator's work around ``mj_step`` does).

Envs: ``transport_v0`` (5 robots, 0.1 s control step of 10 ``mj_step`` of 10 ms) and
``follow_v0`` (a leader and 3 followers, the same step), both as PettingZoo parallel envs,
under two action protocols (``random``: uniform in [-1, 1]², the robots scatter and
episodes end on collisions; ``near-zero``: uniform in [-0.01, 0.01]², the robots stand,
the cheapest physics, so the largest ratio); ``Ant-v5`` with ``action_space.sample()``.
Actions are drawn outside the timed region; resets happen when an episode ends and are
not timed. Rows for the batched env (``transport_v0.vector_env``, 32 copies, random actions, 1 and 2
threads) give its per copy-step time over its ``mj_step`` (issue 22's constraint: ≤ 1.05,
with 1 thread; with 2 the physics of two copies overlaps, so the ratio says little).

Each figure is given as the best round and the median of the rounds: on a shared machine
other processes only slow a round down, and interleaving makes a change of load hit every
env alike. The load average is printed at the start and the end.

``--baseline DIR`` runs our envs (not Ant) from two checkouts instead — this one and DIR,
e.g. a ``git worktree`` of the parent commit — each in its own worker process, their rounds
alternating, and prints both with the ratio of their step times, round by round (the check
that a change slowed nothing down, measured interleaved). ``--profile`` prints where
transport_v0's step goes instead, part by part (timers on the env's own objects, CPU time).
The package measured is the one of this checkout (``--tree DIR``: another checkout's),
whatever is installed.

Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/step_overhead.py [--quick] [--baseline DIR |
--profile] [--tree DIR]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
import timeit
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PYTHON_TARGET_US = 300.0
RATIO_TARGET = 1.2
VECTOR_TARGET = 1.05


class PhysicsClocks:
    """While entered, ``mujoco.mj_step`` is a wrapper that sums its wall time (``wall``) and
    its CPU time (``cpu``, this thread's: what the call cost whatever else the machine runs)
    (ours and Gymnasium's backends both call it through the module)."""

    def __init__(self) -> None:
        self.wall = self.cpu = 0.0
        self._raw = mujoco.mj_step

    def __enter__(self) -> PhysicsClocks:
        raw, wall, cpu = self._raw, time.perf_counter, time.thread_time

        def timed(model, data, nstep=1):
            w, c = wall(), cpu()
            raw(model, data, nstep)
            self.cpu += cpu() - c
            self.wall += wall() - w

        mujoco.mj_step = timed
        return self

    def __exit__(self, *exc) -> None:
        mujoco.mj_step = self._raw


PHYSICS = PhysicsClocks()
Round = tuple[float, float, float, float]  # per step: wall step, wall mj_step, CPU step, CPU mj_step [s]


class Case:
    """One env under one protocol; `run` times ``steps`` steps (a `Round`)."""

    label = ""
    per_copy = 1  # env steps per timed step (the batched env: its copies)

    def run(self, steps: int) -> Round:
        wall = cpu = 0.0
        physics = PHYSICS.wall, PHYSICS.cpu
        for _ in range(steps):
            w, c = self.one()
            wall += w
            cpu += c
        return (wall / steps, (PHYSICS.wall - physics[0]) / steps, cpu / steps,
                (PHYSICS.cpu - physics[1]) / steps)

    def one(self) -> tuple[float, float]:
        """One timed step: (wall, CPU) seconds."""
        raise NotImplementedError


def timed(call, *args) -> tuple[tuple[float, float], Any]:
    """``call(*args)`` timed: ((wall, CPU) seconds, its result)."""
    w, c = time.perf_counter(), time.thread_time()
    result = call(*args)
    c, w = time.thread_time() - c, time.perf_counter() - w
    return (w, c), result


class Ours(Case):
    def __init__(self, task: str, protocol: str, seed: int = 0):
        from formation_mj.envs import follow_v0, transport_v0

        module = {"transport": transport_v0, "follow": follow_v0}[task]
        self.env = module.parallel_env()
        self.agents = self.env.possible_agents
        self.scale = 1.0 if protocol == "random" else 0.01
        self.rng = np.random.default_rng(seed)
        self.env.reset(seed=seed)
        n_robots = len(self.env.sim.robots)
        self.label = f"{task}_v0 ({n_robots} robots), {protocol}"

    def one(self) -> tuple[float, float]:
        actions = {a: self.rng.uniform(-self.scale, self.scale, 2) for a in self.agents}
        seconds, _ = timed(self.env.step, actions)
        if not self.env.agents:
            self.env.reset()
        return seconds


class Vector(Case):
    per_copy = 32

    def __init__(self, threads: int = 1, seed: int = 0):
        from formation_mj.envs import transport_v0

        self.env = transport_v0.vector_env(num_envs=self.per_copy, threads=threads)
        self.env.reset(seed=seed)
        self.rng = np.random.default_rng(seed)
        self.label = f"transport_v0 vector env, {self.per_copy} copies, {threads} thread{'s' * (threads > 1)}"

    def one(self) -> tuple[float, float]:
        actions = self.rng.uniform(-1.0, 1.0, self.env.action_space.shape)
        return timed(self.env.step, actions)[0]  # auto-resets inside, as training sees it


class Ant(Case):
    label = "Gymnasium Ant-v5, action_space.sample()"

    def __init__(self, seed: int = 0):
        import gymnasium

        self.env = gymnasium.make("Ant-v5")
        self.env.reset(seed=seed)
        self.env.action_space.seed(seed)
        self.actions = [self.env.action_space.sample() for _ in range(256)]
        self.k = 0

    def one(self) -> tuple[float, float]:
        self.k += 1
        seconds, out = timed(self.env.step, self.actions[self.k % len(self.actions)])
        if out[2] or out[3]:  # terminated or truncated
            self.env.reset()
        return seconds


OUR_CASES = [("transport", "random"), ("transport", "near-zero"), ("follow", "random"),
             ("follow", "near-zero"), ("vector", "1 thread"), ("vector", "2 threads")]


def make_case(task: str, protocol: str) -> Case:
    return Vector(threads=int(protocol.split()[0])) if task == "vector" else Ours(task, protocol)


def case_steps(case: Case, steps: int) -> int:
    if isinstance(case, Ant):
        return steps * 10  # ~50 µs a step: more steps for a round of comparable length
    if isinstance(case, Vector):
        return max(steps // 10, 3)
    return steps


def summary(rounds: list[Round], per_copy: int = 1) -> dict[str, tuple[float, float]]:
    """(best round, median of rounds) of: the step [µs], its Python (step − mj_step) [µs] and
    step / mj_step, by wall clock and by CPU time (per copy-step for the batched env)."""
    def both(values: list[float]) -> tuple[float, float]:
        return min(values), statistics.median(values)
    return {"step": both([1e6 * r[0] / per_copy for r in rounds]),
            "python": both([1e6 * (r[0] - r[1]) / per_copy for r in rounds]),
            "ratio": both([r[0] / r[1] for r in rounds]),
            "cpu python": both([1e6 * (r[2] - r[3]) / per_copy for r in rounds]),
            "cpu ratio": both([r[2] / r[3] for r in rounds])}


def verdict(value: float, target: float) -> str:
    return f"≤ {target:g}: {'met' if value <= target else 'NOT met'}"


def print_row(label: str, s: dict[str, tuple[float, float]]) -> None:
    def f(key: str, spec: str) -> str:
        best, median = s[key]
        return f"{best:{spec}} ({median:{spec}})"
    if label.endswith("2 threads"):  # mj_step runs in two threads at once: no Python share to speak of
        print(f"    {label:44s} {f('step', '6.0f')}  (the copies' physics in 2 threads)")
        return
    print(f"    {label:44s} {f('step', '6.0f')}  {f('python', '5.0f')}  {f('ratio', '.3f')}  |  "
          f"{f('cpu python', '5.0f')}  {f('cpu ratio', '.3f')}")


HEADER = (f"    {'':44s} {'wall: step µs':15s}  {'Python µs':13s}  {'step/mj_step':15s}  |  "
          f"{'CPU: Python µs':13s}  step/mj_step")


def in_one_process(args) -> None:
    cases: list[Case] = [make_case(*c) for c in OUR_CASES]
    try:
        cases.append(Ant())
    except Exception as err:  # any failure to make it only drops its row
        print(f"    Gymnasium Ant-v5 not available ({type(err).__name__}: {err}); pip install "
              "'gymnasium[mujoco]' (the installed gymnasium's version) to compare with it")
    with PHYSICS:
        for case in cases:  # warm-up
            case.run(case_steps(case, 20))
        rounds: dict[str, list[Round]] = {case.label: [] for case in cases}
        for _ in range(args.rounds):
            for case in cases:
                rounds[case.label].append(case.run(case_steps(case, args.steps)))
    results = {case.label: summary(rounds[case.label], case.per_copy) for case in cases}
    print(f"\n{args.rounds} interleaved rounds; best round (median of rounds); per step (the vector env: per "
          "copy-step); wall clock, and this thread's CPU time (not counting what other processes take)")
    print(HEADER)
    for case in cases:
        print_row(case.label, results[case.label])
    print("\n    targets, by CPU time, best round (wall clock beside):")
    nan = (float("nan"), float("nan"))
    ant = results.get(Ant.label, {"cpu ratio": nan, "ratio": nan})
    for case in cases:
        s = results[case.label]
        cpu, wall = s["cpu ratio"][0], s["ratio"][0]
        if isinstance(case, Ours):
            python = ""
            if case.label.startswith("transport"):
                us = s["cpu python"][0]
                python = f"Python {us:.0f} µs ({verdict(us, PYTHON_TARGET_US)}; wall {s['python'][0]:.0f}); "
            below = "below" if cpu < ant["cpu ratio"][0] else "NOT below"
            theirs = ant["cpu ratio"][0], ant["ratio"][0]
            print(f"    {case.label:44s} {python}step/mj_step {cpu:.3f} ({verdict(cpu, RATIO_TARGET)}; "
                  f"{below} Ant-v5's {theirs[0]:.3f}; wall {wall:.3f} against {theirs[1]:.3f})")
        elif isinstance(case, Vector) and case.label.endswith(" 1 thread"):
            print(f"    {case.label:44s} per copy-step/mj_step {cpu:.3f} ({verdict(cpu, VECTOR_TARGET)}; "
                  f"wall {wall:.3f})")
    threads = [results[c.label]["step"][0] for c in cases if isinstance(c, Vector)]
    print(f"    batched env, 2 threads / 1 thread (wall, best rounds): {threads[0] / threads[1]:.2f}×")


# --- two checkouts, interleaved --------------------------------------------------------------
def worker(case_index: int) -> None:
    """A worker process: builds our case ``case_index``, then for every line ``steps`` on stdin
    prints the `Round` of that many steps."""
    case = make_case(*OUR_CASES[case_index])
    import formation_mj

    with PHYSICS:
        case.run(case_steps(case, 20))
        print("ready", formation_mj.__file__, flush=True)
        for line in sys.stdin:
            print(*case.run(case_steps(case, int(line))), flush=True)


def against_baseline(args) -> None:
    trees = {"this": ROOT, "baseline": Path(args.baseline).resolve()}
    print(f"\nthis checkout {trees['this']} against {trees['baseline']}: each case in two worker processes, "
          f"{args.rounds} rounds alternating between them")
    for index, (task, protocol) in enumerate(OUR_CASES):
        procs = {}
        for name, tree in trees.items():
            env = dict(os.environ, PYTHONPATH=str(tree))  # (and --tree: sys.path first)
            command = [sys.executable, str(Path(__file__).resolve()), "--worker", str(index),
                       "--tree", str(tree)]
            procs[name] = subprocess.Popen(command, cwd=str(tree), env=env, stdin=subprocess.PIPE,
                                           stdout=subprocess.PIPE, text=True)
        for name, proc in procs.items():
            ready = proc.stdout.readline().split()  # type: ignore[union-attr]
            if not ready or ready[0] != "ready" or not ready[1].startswith(str(trees[name])):
                raise RuntimeError(f"the {name} worker did not import its own checkout: {ready}")
        rounds: dict[str, list[Round]] = {name: [] for name in procs}
        for _ in range(args.rounds):
            for name, proc in procs.items():
                proc.stdin.write(f"{args.steps}\n")  # type: ignore[union-attr]
                proc.stdin.flush()  # type: ignore[union-attr]
                wall, wall_phys, cpu, cpu_phys = map(float, proc.stdout.readline().split())  # type: ignore[union-attr]
                rounds[name].append((wall, wall_phys, cpu, cpu_phys))
        for proc in procs.values():
            proc.stdin.close()  # type: ignore[union-attr]
            proc.wait()
        per_copy = Vector.per_copy if task == "vector" else 1
        print(f"  {task}, {protocol}")
        print(HEADER)
        for name in procs:
            print_row(name, summary(rounds[name], per_copy))
        for clock, k in (("wall", 0), ("CPU", 2)):
            paired = [a[k] / b[k] for a, b in zip(rounds["this"], rounds["baseline"])]
            print(f"    step time this/baseline by {clock}, round by round: median "
                  f"{statistics.median(paired):.3f}, range {min(paired):.3f}–{max(paired):.3f}")


# --- where a step's Python goes ----------------------------------------------------------------
PARTS = [  # (label, owner of the method: "env", "copies", "task" or "batch", method)
    ("PettingZoo dicts, infos, action checks", None, None),
    ("action rows", "env", "_action_rows"),
    ("command channel", "channel", "send"),
    ("simulator: set-up, checks (batch.step − mj_step)", "batch", "step"),
    ("energy: motor voltages", "batch", "motor_voltages"),
    ("energy: drawn_energy", "core", "drawn_energy"),
    ("snapshot read (task.after_step)", "task", "after_step"),
    ("observations (copies.observe)", "copies", "observe"),
    ("episode ends (task.termination)", "task", "termination"),
    ("rewards (task.reward)", "task", "reward"),
    ("the core's own (clip, clocks, sums, TaskStep)", None, None),
]


def profile(args) -> None:
    """The CPU time of each part of a transport_v0 step, by timers put on the env's own
    objects (each adds ~2 clock reads, 1–2 µs, to its part)."""
    import formation_mj
    from formation_mj.envs import core

    print(f"\nwhere transport_v0's step goes (5 robots; {formation_mj.__file__}): CPU µs per step, the "
          f"round of {args.rounds} with the least Python, mj_step aside")
    for protocol in ("near-zero", "random"):
        case = Ours("transport", protocol)
        env, copies = case.env, case.env.copies
        owners = {"env": env, "copies": copies, "task": copies.task, "batch": copies.batch,
                  "channel": copies.channel, "core": core}
        spent: dict[str, float] = {}

        def wrap(owner, name, label, spent=spent):
            inner = getattr(owner, name)

            def timed_part(*args, **kwargs):
                start = time.thread_time()
                try:
                    return inner(*args, **kwargs)
                finally:
                    spent[label] = spent.get(label, 0.0) + time.thread_time() - start
            setattr(owner, name, timed_part)

        for label, owner, name in PARTS:
            if owner is not None:
                wrap(owners[owner], name, label)
        wrap(copies, "step", "copies.step")
        best: dict[str, float] | None = None
        with PHYSICS:
            case.run(20)
            for _ in range(args.rounds):
                spent.clear()
                cpu = PHYSICS.cpu
                step, _, step_cpu, phys_cpu = case.run(args.steps)
                split = {k: 1e6 * v / args.steps for k, v in spent.items()}
                split["python"] = 1e6 * (step_cpu - phys_cpu)
                split["mj_step"] = 1e6 * (PHYSICS.cpu - cpu) / args.steps
                if best is None or split["python"] < best["python"]:
                    best = split
        assert best is not None
        sim = "simulator: set-up, checks (batch.step − mj_step)"
        best[sim] -= best["mj_step"]
        inside = sum(best[label] for label, owner, _ in PARTS if owner is not None and label != "action rows")
        best[PARTS[-1][0]] = best["copies.step"] - best["mj_step"] - inside
        best[PARTS[0][0]] = best["python"] - (best["copies.step"] - best["mj_step"]) - best["action rows"]
        print(f"  {protocol}: Python {best['python']:.0f} µs per step (mj_step {best['mj_step']:.0f} µs)")
        for label, _, _ in PARTS:
            print(f"    {label:50s} {best[label]:6.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer rounds and steps")
    parser.add_argument("--baseline", metavar="DIR", help="another checkout to compare with, interleaved")
    parser.add_argument("--profile", action="store_true",
                        help="only where transport_v0's step goes, part by part (CPU time)")
    parser.add_argument("--tree", metavar="DIR", default=str(ROOT),
                        help="the checkout whose formation_mj to measure (default: this one)")
    parser.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    sys.path.insert(0, str(Path(args.tree).resolve()))  # that checkout's package, not an installed one
    if args.worker is not None:
        worker(args.worker)
        return
    args.steps, args.rounds = (60, 4) if args.quick else (150, 10)
    import formation_mj

    print(f"formation_mj step overhead: Python {platform.python_version()}, mujoco {mujoco.__version__}, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at start")
    print(f"    formation_mj from {Path(formation_mj.__file__).parent}")
    sys.path.insert(1, str(Path(__file__).resolve().parent))
    from vector_env_speed import PhysicsTimer  # (the wall-clock mj_step timer of that benchmark)

    clock_us = 1e6 * min(timeit.repeat(time.thread_time, number=10000, repeat=3)) / 10000
    print(f"    the timers add {PhysicsTimer().cost_us() + 2 * clock_us:.2f} µs per mj_step call (a CPU-time "
          f"read costs {clock_us:.2f} µs)")
    start = time.perf_counter()
    if args.profile:
        profile(args)
    elif args.baseline:
        against_baseline(args)
    else:
        in_one_process(args)
    print(f"\nload average {os.getloadavg()[0]:.2f} at end; {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
