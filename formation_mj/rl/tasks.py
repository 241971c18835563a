"""Independent tasks run in this process, on local worker processes, or on Ray.

A comparison's (policy, cell) tasks and a training run's seeds are independent: each is a
picklable spec (a dict) handed to a module-level function that returns a picklable
result. `run_tasks` runs them and hands every result to ``finish`` in this process as it
comes back — so the caller writes the results (an interrupted run keeps every finished
task) and nothing depends on which worker ran a task: each spec carries its own seed. Worker
processes end with the process that started them, even when it is killed outright
(`formation_mj.processes.die_with_parent`).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from formation_mj.errors import ConfigError
from formation_mj.processes import die_with_parent


def run_tasks(function: Callable[[dict], dict], specs: Sequence[dict], finish: Callable[[dict], None],
              workers: int = 0, ray: str | None = None, ray_init: Mapping[str, Any] | None = None,
              cpus_per_task: float = 1) -> None:
    """``finish(function(spec))`` for every spec: in this process (``workers`` 0), on
    ``workers`` spawned processes, or as Ray tasks (``ray`` = "auto"/"local" for a local
    Ray — one already initialized is used as it is — or a cluster's address; the package
    must be importable on its workers; each task asks Ray for ``cpus_per_task`` CPUs)."""
    if ray is not None:
        _run_ray(function, specs, finish, ray, ray_init, cpus_per_task)
    elif workers > 0:
        _run_processes(function, specs, finish, workers)
    else:
        for spec in specs:
            finish(function(spec))


def _run_processes(function, specs, finish, workers: int) -> None:
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=die_with_parent, initargs=(os.getpid(),))
    try:
        futures = [pool.submit(function, spec) for spec in specs]
        for future in as_completed(futures):
            finish(future.result())
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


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
