"""The one runner of independent tasks: in this process, on local worker processes, or on Ray.

A comparison's (policy, cell) tasks, a tuning trial's, a training run's seeds and the gap
table's runs are independent: each is a picklable spec (a dict) handed to a module-level
function that returns a picklable result. `run_tasks` runs them and hands every result to
``finish`` in this process as it comes back — so the caller writes the results (an
interrupted study keeps every finished task) and nothing depends on which worker ran a task:
each spec carries its own seed.

Worker processes end with the process that started them, even when it is killed outright
(SIGKILL, the OOM killer), where they would be reparented and run on — about 460 MB each,
with multiprocessing's resource tracker beside them: `die_with_parent` asks Linux to send the
worker a signal when its parent dies (``prctl(PR_SET_PDEATHSIG)``) and ends it at once if the
parent is already gone. Imports nothing of the package but its errors.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from formation_mj.errors import ConfigError

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(parent: int | None = None, signum: int = signal.SIGTERM) -> None:
    """In a worker: ``signum`` when the parent dies (Linux; SIGTERM lets the worker tidy up,
    SIGKILL is for a worker whose own SIGTERM handler would only stop its current job and
    then wait for the dead parent's next one); exit now if ``parent`` (its pid, when the
    caller knows it) is already gone."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0)
    except (OSError, AttributeError):  # no prctl: the worker lives as before
        return
    if parent is not None and os.getppid() != parent:
        os._exit(1)  # the parent died before the request took effect


def run_tasks(function: Callable[[dict], dict], specs: Sequence[dict], finish: Callable[[dict], None],
              workers: int = 0, ray: str | None = None, ray_init: Mapping[str, Any] | None = None,
              cpus_per_task: float = 1, *, on_parent_death: int = signal.SIGTERM,
              stop_on_error: bool = False) -> None:
    """``finish(function(spec))`` for every spec: in this process (``workers`` 0), on
    ``workers`` spawned processes (given the specs in order, as workers free up), or as Ray
    tasks (``ray`` = "auto"/"local" for a local Ray — one already initialized is used as it
    is — or a cluster's address; the package must be importable on its workers; each task
    asks Ray for ``cpus_per_task`` CPUs).

    Local workers get ``on_parent_death`` when this process dies (`die_with_parent`; SIGKILL
    for tasks whose own SIGTERM handler would only stop the task). ``stop_on_error``: the
    workers ignore Ctrl-C and this process ends them (`stop_workers`) when anything goes
    wrong here — an interrupt, a failed task — for tasks that have nothing to save; without
    it a Ctrl-C reaches the workers too and the tasks in flight finish their own way (a
    training run saves its checkpoint) before this returns.
    """
    if ray is not None:
        _run_ray(function, specs, finish, ray, ray_init, cpus_per_task)
    elif workers > 0:
        _run_processes(function, specs, finish, workers, on_parent_death, stop_on_error)
    else:
        for spec in specs:
            finish(function(spec))


def _worker_init(parent: int, on_parent_death: int, ignore_sigint: bool) -> None:
    die_with_parent(parent, on_parent_death)
    if ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_processes(function, specs, finish, workers: int, on_parent_death: int, stop_on_error: bool) -> None:
    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(max_workers=min(workers, max(1, len(specs))),
                               mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init,
                               initargs=(os.getpid(), on_parent_death, stop_on_error))
    futures: dict = {}
    try:
        futures = {pool.submit(function, spec): i for i, spec in enumerate(specs)}
        pending = set(futures)
        while pending:
            # a timeout, so that this thread wakes to run a signal handler: a signal the
            # kernel handed to the pool's own thread would otherwise wait for a result
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for future in sorted(finished, key=futures.__getitem__):
                finish(future.result())
    except BaseException:
        if stop_on_error:
            for future in futures:
                future.cancel()
            stop_workers([p for p in multiprocessing.active_children() if p not in before])
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def stop_workers(processes: Sequence[multiprocessing.process.BaseProcess], grace: float = 10.0) -> None:
    """End worker processes: SIGTERM every 0.1 s until each has exited — a task with a
    SIGTERM handler (a scenario run's) stops at its next step, and a worker that has already
    taken its next task gets the signal again there, or between tasks, where it ends;
    SIGKILL after ``grace`` seconds."""
    deadline = time.monotonic() + grace
    while any(p.is_alive() for p in processes):
        late = time.monotonic() > deadline
        for process in processes:
            try:
                if process.is_alive():
                    process.kill() if late else process.terminate()
            except (OSError, AttributeError, ValueError):
                pass
        if late:
            break
        time.sleep(0.1)


def _run_ray(function, specs, finish, address: str, init: Mapping[str, Any] | None,
             cpus_per_task: float) -> None:
    try:
        import ray
    except ImportError:
        raise ConfigError("--ray", "ray is not installed (pip install 'formation-mj[ray]')") from None
    started = False
    if not ray.is_initialized():
        kwargs = {"include_dashboard": False, "log_to_driver": False, **dict(init or {})}
        if address not in ("auto", "local"):
            kwargs["address"] = address
        ray.init(**kwargs)
        started = True
    try:
        remote = ray.remote(num_cpus=cpus_per_task)(function)
        refs = [remote.remote(spec) for spec in specs]
        while refs:
            ready, refs = ray.wait(refs, num_returns=1)
            finish(ray.get(ready[0]))
    finally:
        if started:
            ray.shutdown()
