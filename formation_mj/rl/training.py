"""PPO training on the testbed's environments, and loading what it saved.

`train_ppo` — PPO (``MlpPolicy``) on ``transport`` (`formation_mj.envs.transport_v0`, the
robots sharing one policy: its vector env through `formation_mj.rl.vec_env.BatchedVecEnv`, or
with worker processes the parameter-sharing adapter `formation_mj.rl.vec_env.ParallelVecEnv`),
``follow`` (`formation_mj.envs.follow_v0`, the followers sharing one policy the same two ways) or
``tracking`` (``formation_mj/Tracking-v0`` through SB3's own ``make_vec_env``), with
checkpoints, resume, TensorBoard logs, a progress bar, seeds and a learning-curve CSV;
`load_policy` reads back what it saved and `evaluate_sb3` evaluates it with
`formation_mj.rl.evaluation`. Why the adapter and not SuperSuit: `formation_mj.rl.vec_env`.
"""

from __future__ import annotations

import collections
import contextlib
import csv
import functools
import json
import math
import os
import pickle
import re
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from formation_mj.envs import TRACKING_ID
from formation_mj.errors import ConfigError
from formation_mj.pipeline.output import LOCK_FILE, FolderLock, linked_folder, written_aside
from formation_mj.rl.evaluation import ENV_NAMES
from formation_mj.rl.policy_files import (  # noqa: F401 (NormalizedPolicy, ObservationStatistics re-exported)
    NormalizedPolicy,
    ObservationStatistics,
    check_train_config,
)
from formation_mj.rl.vec_env import BatchedVecEnv, make_parallel_vec_env

if TYPE_CHECKING:
    from tqdm import tqdm

CONFIG_FILE = "train_config.json"
CURVE_FILE = "learning_curve.csv"
MODEL_FILE = "model.zip"
VECNORM_FILE = "vecnormalize.pkl"
CHECKPOINT_DIR = "checkpoints"
CHECKPOINT_PREFIX = "ppo"


# --- environment factories (module-level so that worker processes can unpickle them) -------
def make_transport_env(**env_kwargs):
    """A new `formation_mj.envs.transport_v0` ParallelEnv."""
    from formation_mj.envs import transport_v0

    return transport_v0.parallel_env(**env_kwargs)


def make_follow_env(**env_kwargs):
    """A new `formation_mj.envs.follow_v0` ParallelEnv."""
    from formation_mj.envs import follow_v0

    return follow_v0.parallel_env(**env_kwargs)


def make_tracking_env(**env_kwargs):
    """A new ``formation_mj/Tracking-v0`` Gymnasium env (with its registered TimeLimit)."""
    import gymnasium as gym  # the id is registered by importing formation_mj

    return gym.make(TRACKING_ID, **env_kwargs)


def physics_timestep(env_name: str, env_kwargs: Mapping[str, Any]) -> float:
    """The MuJoCo step [s] the env ``env_name`` with ``env_kwargs`` runs (its preset's,
    under its fixed conditions): what a run's ``train_config.json`` records as the physics it
    was trained on."""
    from formation_mj.rl.evaluation import make_env

    env = make_env(env_name, **dict(env_kwargs))
    try:
        return float(getattr(env, "unwrapped", env).sampler.fixed().physics.physics_timestep)
    finally:
        env.close()


def _check_env_name(env_name: str) -> str:
    if env_name not in ENV_NAMES:
        raise ConfigError("env", f"{env_name!r} is not one of {', '.join(ENV_NAMES)}")
    return env_name


# --- callbacks -----------------------------------------------------------------------------
class LearningCurveCallback(BaseCallback):
    """Appends one CSV row per rollout in which episodes finished: SB3 timesteps, number
    of episodes, their mean return and mean length (from the ``episode`` infos that
    Monitor / VecMonitor write). For a multi-agent vector each episode is seen once per
    agent slot; ``agents_per_episode`` turns slot counts back into episode counts."""

    def __init__(self, path: Path, agents_per_episode: int = 1):
        super().__init__()
        self.path = Path(path)
        self.agents_per_episode = agents_per_episode
        self._returns: list[float] = []
        self._lengths: list[int] = []

    def _on_training_start(self) -> None:
        if not self.path.exists() or self.path.stat().st_size == 0:
            with self.path.open("w", newline="") as f:
                csv.writer(f).writerow(["timesteps", "episodes", "mean_return",
                                        "mean_length"])

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            ep = info.get("episode")
            if ep is not None:
                self._returns.append(float(ep["r"]))
                self._lengths.append(int(ep["l"]))
        return True

    def _flush(self) -> None:
        if not self._returns:
            return
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow([
                self.num_timesteps,
                round(len(self._returns) / self.agents_per_episode, 2),
                f"{np.mean(self._returns):.6g}", f"{np.mean(self._lengths):.6g}"])
        self._returns.clear()
        self._lengths.clear()

    def _on_rollout_end(self) -> None:
        self._flush()

    def _on_training_end(self) -> None:
        self._flush()


class TqdmCallback(BaseCallback):
    """A tqdm bar over the timesteps of this learn() call (SB3's own progress bar needs
    ``rich`` too; this one needs tqdm only), showing the mean return and length of the last
    100 episodes (from the ``episode`` infos of Monitor / VecMonitor) as it learns."""

    def __init__(self, total: int, initial: int = 0):
        super().__init__()
        self.total = total
        self.initial = initial
        self.bar: tqdm | None = None  # made in _on_training_start
        self._episodes: collections.deque = collections.deque(maxlen=100)

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=self.total, initial=self.initial, unit="step",
                        dynamic_ncols=True, desc="PPO")

    def _on_step(self) -> bool:
        assert self.bar is not None  # SB3 starts the training (_on_training_start) before any step
        self.bar.update(self.training_env.num_envs)
        for info in self.locals.get("infos", []):
            if "episode" in info:
                self._episodes.append((float(info["episode"]["r"]), int(info["episode"]["l"])))
        return True

    def _on_rollout_end(self) -> None:
        if self._episodes:
            returns, lengths = zip(*self._episodes)
            assert self.bar is not None  # made in _on_training_start, before any rollout
            self.bar.set_postfix(ret=f"{np.mean(returns):.4g}", len=f"{np.mean(lengths):.0f}")

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


# --- training ------------------------------------------------------------------------------
def _checkpoints(out_dir: Path) -> list[tuple[int, Path]]:
    found = []
    for path in (out_dir / CHECKPOINT_DIR).glob(f"{CHECKPOINT_PREFIX}_*_steps.zip"):
        m = re.fullmatch(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip", path.name)
        if m:
            found.append((int(m.group(1)), path))
    return sorted(found)


def latest_checkpoint(out_dir: str | Path) -> Path | None:
    """The checkpoint with the most timesteps under ``out_dir/checkpoints``, or None."""
    found = _checkpoints(Path(out_dir))
    return found[-1][1] if found else None


def _vecnormalize_of(checkpoint: Path) -> Path:
    match = re.fullmatch(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip", checkpoint.name)
    assert match is not None  # checkpoints are found (_checkpoints) or named by that pattern
    steps = match.group(1)
    return checkpoint.with_name(f"{CHECKPOINT_PREFIX}_vecnormalize_{steps}_steps.pkl")


DEFAULT_PPO_KWARGS: dict[str, Any] = {
    # n_steps (per slot) is set by train_ppo: about 2048 samples a rollout, a multiple of
    # batch_size. The rest are SB3's defaults.
    "batch_size": 64,
    "n_epochs": 10,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "learning_rate": 3e-4,
    "ent_coef": 0.0,
    "clip_range": 0.2,
}


_PPO_FIXED = ("policy", "env", "seed", "device", "tensorboard_log", "verbose", "_init_setup_model")


def _check_ppo_kwargs(ppo_kwargs: Mapping[str, Any]) -> None:
    import inspect

    from stable_baselines3 import PPO

    allowed = [p for p in inspect.signature(PPO.__init__).parameters
               if p not in ("self", *_PPO_FIXED)]
    for key in ppo_kwargs:
        if key not in allowed:
            raise ConfigError(f"ppo_kwargs.{key}", f"not a PPO keyword here; allowed: "
                                                   f"{', '.join(allowed)}")


def _make_training_env(env_name: str, n_envs: int, n_workers: int, env_kwargs: dict,
                       seed: int, threads: int = 1):
    """The vector env PPO trains on, and how many slots one episode occupies."""
    if env_name in ("transport", "follow"):  # parameter sharing over the robots that act
        from stable_baselines3.common.vec_env import VecMonitor

        from formation_mj.envs import follow_v0, transport_v0

        module, make_env = ((transport_v0, make_transport_env) if env_name == "transport"
                            else (follow_v0, make_follow_env))
        if n_workers == 0:  # the copies batched in this process, their physics in C threads
            venv = BatchedVecEnv(module.vector_env(num_envs=n_envs, threads=threads, **env_kwargs))
            venv.seed(seed)
            return VecMonitor(venv), venv.n_agents
        # Build one copy here first: bad keywords raise ConfigError in this process.
        make_env(**env_kwargs).close()
        venv = make_parallel_vec_env(functools.partial(make_env, **env_kwargs),
                                     n_copies=n_envs, n_workers=n_workers, seed=seed)
        return VecMonitor(venv), venv.n_agents
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    make_tracking_env(**env_kwargs).close()
    cls = SubprocVecEnv if n_workers > 0 else DummyVecEnv
    return make_vec_env(make_tracking_env, n_envs=n_envs, seed=seed, vec_env_cls=cls,
                        env_kwargs=env_kwargs), 1


def _cut_curve(path: Path, timesteps: int) -> None:
    """Drop the learning-curve rows past ``timesteps``: an interrupted run wrote them after its
    last checkpoint, and the resumed run learns that stretch again."""
    if not path.exists():
        return
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    kept = [rows[0]] + [r for r in rows[1:] if r and r[0].isdigit() and int(r[0]) <= timesteps]
    if len(kept) != len(rows):
        with path.open("w", newline="") as f:
            csv.writer(f).writerows(kept)


def train_ppo(env_name: str, total_timesteps: int, out_dir: str | Path, seed: int = 0,
              n_envs: int = 2, n_workers: int = 0, env_kwargs: Mapping[str, Any] | None = None,
              resume: bool = False, ppo_kwargs: Mapping[str, Any] | None = None,
              progress: bool = True, checkpoint_every: int = 50_000, normalize: bool = False,
              torch_threads: int | None = 1, verbose: int = 0, threads: int = 1):
    """Train PPO (``MlpPolicy``, CPU) on ``transport``, ``follow`` or ``tracking`` and save it
    under ``out_dir``.

    Args:
        env_name: ``"transport"`` (PettingZoo, parameter sharing through `ParallelVecEnv`;
            SB3 timesteps are agent-steps, ``n_robots`` per environment step), ``"follow"``
            (the same with ``n_followers`` agents) or ``"tracking"`` (Gymnasium
            ``formation_mj/Tracking-v0``, ``make_vec_env``).
        total_timesteps: the run's total (SB3) timesteps. With ``resume=True`` the run
            continues from its latest checkpoint up to this total (nothing is trained if the
            checkpoint already has it).
        out_dir: run folder. Written: the final policy in the safe format
            (`formation_mj.rl.policy_files`: ``policy.json``, ``policy_weights.pt``,
            ``obs_normalization.npz``: what `load_policy` reads and a user can share),
            SB3's ``model.zip`` beside it and ``checkpoints/ppo_<N>_steps.zip`` (every
            ``checkpoint_every`` timesteps and at the end: what ``resume`` continues from),
            ``learning_curve.csv``, ``train_config.json``, TensorBoard logs under ``tb/``, and
            with ``normalize`` ``vecnormalize.pkl`` (and one per checkpoint).
        seed: PPO's seed (torch, action sampling) and the environments' (copy ``j`` is reset
            with ``seed + j``).
        n_envs: environment copies (transport: ``n_envs × n_robots`` slots).
        n_workers: 0 runs the copies in this process (transport, follow: batched,
            `formation_mj.rl.vec_env.BatchedVecEnv` over ``transport_v0.vector_env`` /
            ``follow_v0.vector_env``); ``W > 0``
            uses worker processes (transport, follow: ``W`` workers sharing the copies through
            `ParallelVecEnv`; tracking: SB3's SubprocVecEnv, one process per copy).
        threads: transport and follow with ``n_workers=0``: C threads stepping the copies' physics.
        env_kwargs: keywords of the environment (``backend``, ``preset``, ``n_robots``,
            ``max_cycles``, …), saved in ``train_config.json`` for evaluation.
        resume: continue from the latest checkpoint (``reset_num_timesteps=False``: the step
            count, the TensorBoard run and the learning curve continue).
        ppo_kwargs: overrides of `DEFAULT_PPO_KWARGS` and of ``n_steps`` (per slot).
        progress: show a tqdm progress bar.
        checkpoint_every: timesteps between checkpoints.
        normalize: wrap in ``VecNormalize`` (observations and rewards); its statistics are
            saved with the model and used by `load_policy`.
        torch_threads: ``torch.set_num_threads`` (1 suits the small MLP on 2 cores); None
            leaves torch's default.

    Returns:
        The trained ``PPO`` model (its env is closed).
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecNormalize

    _check_env_name(env_name)
    for name, value, low in (("total_timesteps", total_timesteps, 1), ("n_envs", n_envs, 1),
                             ("n_workers", n_workers, 0), ("threads", threads, 1),
                             ("checkpoint_every", checkpoint_every, 1)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
            raise ConfigError(name, f"{value!r} must be an integer >= {low}")
    if env_name in ("transport", "follow") and n_workers > n_envs:
        raise ConfigError("n_workers", f"{n_workers} workers for {n_envs} environment copies; "
                                       f"use at most --n-envs")
    out_dir = Path(out_dir)
    if out_dir.is_symlink():  # trained into the folder it links to (a dangling link is refused)
        linked_folder(out_dir, "out_dir")
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError("out_dir", f"{out_dir} exists and is not a folder")
    _check_ppo_kwargs(ppo_kwargs or {})
    config_path = out_dir / CONFIG_FILE
    # bad input (the folder, the env keywords) before anything is made
    checkpoint, saved, env_kwargs = _starting_point(out_dir, env_name, resume, env_kwargs)
    if torch_threads is not None:
        torch.set_num_threads(torch_threads)
    venv, agents_per_episode = _make_training_env(env_name, n_envs, n_workers, env_kwargs, seed, threads)
    made = not out_dir.exists()  # removed again (if still empty) when the run fails
    try:
        lock = FolderLock(out_dir, "out_dir", "training").acquire()
    except BaseException:
        venv.close()
        raise
    finished = False
    try:
        # again under the lock: another training may have written here meanwhile
        _starting_point(out_dir, env_name, resume, env_kwargs)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / CHECKPOINT_DIR).mkdir(exist_ok=True)
        if checkpoint is not None:
            vn_path = _vecnormalize_of(checkpoint)
            if vn_path.exists():
                venv = VecNormalize.load(str(vn_path), venv)
                venv.training = True
            model = PPO.load(str(checkpoint), env=venv, device="cpu",
                             tensorboard_log=str(out_dir / "tb"), verbose=verbose)
            # fresh, reproducible randomness for the continued part
            model.set_random_seed(seed + model.num_timesteps)
            _cut_curve(out_dir / CURVE_FILE, model.num_timesteps)
        else:
            if normalize:
                venv = VecNormalize(venv, gamma=dict(DEFAULT_PPO_KWARGS,
                                                     **(ppo_kwargs or {}))["gamma"])
            kwargs = dict(DEFAULT_PPO_KWARGS, **(ppo_kwargs or {}))
            if "n_steps" not in kwargs:  # ~2048 samples a rollout, a multiple of batch_size
                q = kwargs["batch_size"] // math.gcd(kwargs["batch_size"], venv.num_envs)
                kwargs["n_steps"] = max(q * math.ceil(2048 / venv.num_envs / q), q)
            try:
                model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=verbose,
                            tensorboard_log=str(out_dir / "tb"), **kwargs)
            except (AssertionError, ValueError) as err:  # SB3 checks its keywords with asserts
                raise ConfigError("ppo_kwargs", f"PPO refuses them: {err}") from None
            (out_dir / CURVE_FILE).unlink(missing_ok=True)  # a fresh run, a fresh curve
        config = {
            "env_name": env_name, "env_kwargs": env_kwargs, "seed": seed, "n_envs": n_envs,
            "n_workers": n_workers, "threads": threads, "normalize": isinstance(venv, VecNormalize),
            "ppo_kwargs": dict(ppo_kwargs or {}), "total_timesteps": total_timesteps,
            "agents_per_episode": agents_per_episode,
            "physics_timestep": physics_timestep(env_name, env_kwargs),
        }
        if checkpoint is not None:
            config["ppo_kwargs"] = saved.get("ppo_kwargs", {})  # a resumed model keeps its own
            config["resumed"] = saved.get("resumed", []) + [
                {"from": checkpoint.name, "seed": seed, "n_envs": n_envs}]
        with written_aside(config_path) as partial:
            partial.write_text(json.dumps(config, indent=2, default=str) + "\n")

        start = model.num_timesteps
        remaining = total_timesteps - start if checkpoint is not None else total_timesteps
        callbacks = [
            CheckpointCallback(save_freq=max(checkpoint_every // venv.num_envs, 1),
                               save_path=str(out_dir / CHECKPOINT_DIR),
                               name_prefix=CHECKPOINT_PREFIX,
                               save_vecnormalize=isinstance(venv, VecNormalize)),
            LearningCurveCallback(out_dir / CURVE_FILE, agents_per_episode),
        ]
        if progress:
            callbacks.append(TqdmCallback(total=total_timesteps, initial=start))
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=CallbackList(callbacks),
                        reset_num_timesteps=checkpoint is None, tb_log_name="PPO")
        final = out_dir / CHECKPOINT_DIR / f"{CHECKPOINT_PREFIX}_{model.num_timesteps}_steps.zip"
        saves: list[tuple[PPO | VecNormalize, Path]] = [(model, final), (model, out_dir / MODEL_FILE)]
        stats: dict[str, Any] = {}  # save_safe's obs_rms, clip_obs, epsilon
        if isinstance(venv, VecNormalize):
            saves += [(venv, _vecnormalize_of(final)), (venv, out_dir / VECNORM_FILE)]
            if venv.norm_obs:
                stats = {"obs_rms": venv.obs_rms, "clip_obs": venv.clip_obs, "epsilon": venv.epsilon}
        for saved_object, path in saves:  # the VecNormalize of a checkpoint after its model
            with written_aside(path) as partial:
                saved_object.save(str(partial))
        from formation_mj.rl.policy_files import save_safe

        save_safe(model, out_dir, config=config, **stats)  # what is shared: no pickle
        finished = True
    except OSError as err:  # a full disk: one line, and --resume finds a whole checkpoint
        _drop_broken_checkpoints(out_dir)
        last = latest_checkpoint(out_dir)
        then = (f"the last whole checkpoint is {CHECKPOINT_DIR}/{last.name}: make room and continue with "
                f"--resume" if last is not None else "no checkpoint was written: make room and start again")
        raise ConfigError("out_dir",
                          f"{out_dir}: cannot write there ({err.strerror or err}); {then}") from None
    finally:
        venv.close()
        lock.release()
        if made and not finished:
            with contextlib.suppress(OSError):  # only if nothing was written into it
                (out_dir / CHECKPOINT_DIR).rmdir()
                out_dir.rmdir()
    return model


def _starting_point(out_dir: Path, env_name: str, resume: bool, env_kwargs: Mapping[str, Any] | None
                    ) -> tuple[Path | None, dict[str, Any], dict[str, Any]]:
    """Where a run into ``out_dir`` starts: (the checkpoint to resume or None, the saved
    train_config or {}, the env keywords — a resumed run's own, overridden by those given).
    `ConfigError` for a resume without a checkpoint or of another task, and for a fresh run
    into a folder that holds one."""
    env_kwargs = dict(env_kwargs or {})
    config_path = out_dir / CONFIG_FILE
    if not resume:
        if latest_checkpoint(out_dir) is not None:
            raise ConfigError("out_dir", f"{out_dir} holds an earlier training run; choose another "
                                         f"folder or add --resume (resume=True) to continue it")
        # a run that never reached its first checkpoint (its train_config.json is there) starts
        # again in place; any other non-empty folder is not ours to write into
        if out_dir.is_dir() and not config_path.is_file() and any(
                e.name != LOCK_FILE for e in out_dir.iterdir()):
            raise ConfigError("out_dir", f"{out_dir} is not empty and holds no training run; choose a new "
                                         f"or empty folder")
        return None, {}, env_kwargs
    checkpoint = latest_checkpoint(out_dir)
    if checkpoint is None:
        raise ConfigError("resume", f"no checkpoint under {out_dir / CHECKPOINT_DIR}")
    saved: dict = {}
    if config_path.exists():
        saved = json.loads(config_path.read_text())
        if saved.get("env_name") != env_name:
            raise ConfigError("resume", f"{out_dir} holds a {saved.get('env_name')} run, "
                                        f"not {env_name}")
        # the run goes on in the environment it started in; given keywords override
        env_kwargs = dict(saved.get("env_kwargs", {}), **env_kwargs)
    return checkpoint, saved, env_kwargs


def _drop_broken_checkpoints(out_dir: Path) -> None:
    """Remove the checkpoints a failed write (a full disk) left unfinished — a zip that does
    not read whole, or a VecNormalize pickle that does not end in pickle's STOP opcode
    (checked without unpickling) — each with its pair, so that `latest_checkpoint` is whole."""
    for _, checkpoint in _checkpoints(out_dir):
        stats = _vecnormalize_of(checkpoint)
        try:
            with zipfile.ZipFile(checkpoint) as archive:
                whole = archive.testzip() is None
            if whole and stats.exists():
                with stats.open("rb") as f:
                    f.seek(-1, os.SEEK_END)
                    whole = f.read(1) == pickle.STOP
        except (OSError, zipfile.BadZipFile, EOFError):
            whole = False
        if not whole:
            checkpoint.unlink(missing_ok=True)
            stats.unlink(missing_ok=True)


# --- loading and evaluation ----------------------------------------------------------------
def _train_seed(spec: dict) -> dict:
    """One seed of `train_seeds` (module level: worker processes and Ray pickle it)."""
    import time

    start = time.perf_counter()
    model = train_ppo(spec["env_name"], spec["total_timesteps"], spec["out_dir"], seed=spec["seed"],
                      progress=False, **spec["kwargs"])
    curve = Path(spec["out_dir"]) / CURVE_FILE
    rows = list(csv.DictReader(curve.open())) if curve.exists() else []
    return {"seed": spec["seed"], "out_dir": str(spec["out_dir"]), "timesteps": int(model.num_timesteps),
            "wall_s": round(time.perf_counter() - start, 2),
            "final_mean_return": float(rows[-1]["mean_return"]) if rows else None,
            "final_mean_length": float(rows[-1]["mean_length"]) if rows else None}


def train_seeds(env_name: str, total_timesteps: int, out_dir: str | Path, seeds, *, ray: str | None = None,
                parallel: int = 0, **kwargs: Any) -> list[dict]:
    """`train_ppo` once per seed, into ``out_dir/seed_<s>/``, through the engine the
    comparisons use (`formation_mj.processes.run_tasks`): one after the other in this process,
    on ``parallel`` local processes, or as Ray tasks (``ray`` = "auto" or a cluster's
    address; each task asks for ``threads`` CPUs). The seed alone decides a run, whichever
    worker trains it. Writes ``out_dir/seeds.json`` (per seed: folder, timesteps, wall time,
    the last learning-curve row) and returns its records, in seed order."""
    from formation_mj.processes import run_tasks

    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ConfigError("seeds", f"expected distinct seeds, got {seeds}")
    out_dir = Path(out_dir)
    specs = [{"env_name": env_name, "total_timesteps": total_timesteps, "seed": s,
              "out_dir": str(out_dir / f"seed_{s}"), "kwargs": dict(kwargs)} for s in seeds]
    results: dict[int, dict] = {}

    def finish(result: dict) -> None:
        results[result["seed"]] = result
        print(f"seed {result['seed']}: {result['timesteps']} timesteps in {result['wall_s']:.0f} s, "
              f"last mean return {result['final_mean_return']}", flush=True)

    run_tasks(_train_seed, specs, finish, workers=parallel, ray=ray,
              cpus_per_task=max(1, int(kwargs.get("threads", 1))))
    records = [results[s] for s in seeds]
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "seeds.json").write_text(json.dumps(records, indent=2) + "\n")
    return records


def _run_dir_of(path: Path) -> Path:
    """The run folder of a model file (``model.zip`` lies in it, checkpoints one below)."""
    for folder in (path.parent, path.parent.parent):
        if (folder / CONFIG_FILE).exists():
            return folder
    return path.parent


def resolve_model_path(path: str | Path) -> Path:
    """The file a model path names: a run folder's ``policy.json`` (the safe format) or its
    ``model.zip``, or the file itself."""
    from formation_mj.rl.policy_files import SAFE_FILE, is_safe

    path = Path(path)
    if path.is_dir():
        path = path / SAFE_FILE if is_safe(path) else path / MODEL_FILE
    if not path.exists() and path.suffix != ".zip" and path.with_suffix(".zip").exists():
        path = path.with_suffix(".zip")
    if not path.is_file():
        raise ConfigError("MODEL",
                          f"{path}: no such model file (a run folder holds policy.json or model.zip)")
    return path


def load_config(path: str | Path) -> dict:
    """The ``train_config.json`` of the run a model belongs to ({} if there is none)."""
    config = _run_dir_of(resolve_model_path(path)) / CONFIG_FILE
    if not config.exists():
        return {}
    try:
        value = json.loads(config.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ConfigError(str(config), f"unreadable ({err})") from None
    return check_train_config(value, str(config))


PICKLE_WARNING = ("SB3 zips and VecNormalize .pkl files are pickles: loading one runs whatever code "
                  "the file carries")


def load_policy(path: str | Path, allow_pickle: bool = False):
    """Load a saved PPO policy (a run folder, its ``policy.json``, or an SB3 ``.zip``) on the
    CPU for acting.

    The safe format (`formation_mj.rl.policy_files`: ``policy.json``, ``policy_weights.pt``,
    ``obs_normalization.npz``) is loaded without unpickling anything, and is preferred when a
    run folder or a model's folder holds it. An SB3 ``.zip`` (and its ``vecnormalize.pkl``)
    is a pickle and is loaded only with ``allow_pickle=True`` (`ConfigError` otherwise).

    Returns SB3's policy or model, or a `NormalizedPolicy` around it when observation
    statistics were saved with it; either has ``predict(obs, deterministic=True)``. The run's
    ``train_config.json`` is attached as ``policy.train_config`` when present.
    """
    from formation_mj.rl.policy_files import SAFE_FILE, is_safe, load_safe

    path = resolve_model_path(path)
    folder = path.parent
    checkpoint = re.fullmatch(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip", path.name)
    if path.name == SAFE_FILE or (not checkpoint and path.name == MODEL_FILE and is_safe(folder)):
        policy = load_safe(folder)
        config = load_config(folder / SAFE_FILE)
        if config:
            policy.train_config = config
        return policy
    if not allow_pickle:
        raise ConfigError("MODEL", f"{path}: {PICKLE_WARNING}; give a run folder in the safe format "
                                   f"(policy.json; `train` writes it), or pass --allow-pickle "
                                   f"(allow_pickle=True) for a file you trust")
    return _load_pickled(path, checkpoint is not None)


def _load_pickled(path: Path, checkpoint: bool):
    """``PPO.load`` and its VecNormalize pickle (only behind ``allow_pickle``)."""
    import pickle

    from stable_baselines3 import PPO

    try:
        model = PPO.load(str(path), device="cpu")
    except Exception as err:  # noqa: BLE001 — a corrupt/foreign file is bad input
        raise ConfigError("MODEL", f"{path}: not a PPO model ({type(err).__name__}: {err})") from err
    vn = _vecnormalize_of(path) if checkpoint else path.with_name(VECNORM_FILE)
    # the PPO, or the PPO behind its observation statistics; either gets the run's
    # train_config as an attribute (load_policy's duck-typed result)
    policy: Any = model
    if vn.exists():
        try:
            with vn.open("rb") as f:
                stats = pickle.load(f)
            norm_obs, obs_rms, clip_obs, epsilon = (stats.norm_obs, stats.obs_rms, stats.clip_obs,
                                                    stats.epsilon)
        except Exception as err:  # noqa: BLE001
            raise ConfigError("MODEL",
                              f"{vn}: not VecNormalize statistics ({type(err).__name__}: {err})") from None
        if norm_obs:
            policy = NormalizedPolicy(model, obs_rms, clip_obs, epsilon)
    policy.train_config = load_config(path)
    return policy


def convert_to_safe(path: str | Path, allow_pickle: bool = False) -> list[Path]:
    """Write the safe format of the SB3 model at ``path`` (and its VecNormalize statistics)
    beside it; loading the zip unpickles it, so ``allow_pickle`` must be given. Returns the
    files written."""
    from formation_mj.rl.policy_files import save_safe

    path = resolve_model_path(path)
    if path.suffix != ".zip":
        raise ConfigError("MODEL", f"{path}: expected an SB3 .zip to convert")
    if not allow_pickle:
        raise ConfigError("MODEL", f"{path}: converting loads it, and {PICKLE_WARNING}; pass "
                                   f"allow_pickle=True for a file you trust")
    policy = _load_pickled(path, bool(re.fullmatch(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip", path.name)))
    model = policy.model if isinstance(policy, NormalizedPolicy) else policy
    stats = {} if not isinstance(policy, NormalizedPolicy) else \
        {"obs_rms": policy.obs_rms, "clip_obs": policy.clip_obs, "epsilon": policy.epsilon}
    return save_safe(model, path.parent, config=policy.train_config, **stats)


def evaluate_sb3(model_path: str | Path, episodes: int = 10, seed: int = 0,
                 env_overrides: Mapping[str, Any] | None = None, allow_pickle: bool = False,
                 video: str | Path | None = None) -> dict:
    """Evaluate a saved model on the environment it was trained on (``train_config.json``),
    with ``env_overrides`` (e.g. another ``preset``) on top of the training keywords.

    Runs `formation_mj.rl.evaluation.evaluate` (which wraps the model with
    `formation_mj.rl.policies.from_sb3`): the same metrics as scenario runs, plus return and
    episode length (``allow_pickle``: as `load_policy`; ``video``: the first episode, seed
    ``seed``, also rendered into that mp4). Returns a JSON-ready dict."""
    policy = load_policy(model_path, allow_pickle=allow_pickle)
    config = policy.train_config
    if "env_name" not in config:
        raise ConfigError("MODEL", f"{model_path}: no {CONFIG_FILE} beside the model, so the "
                                   f"environment it was trained on is unknown")
    env_name = config["env_name"]
    env_kwargs = dict(config.get("env_kwargs", {}), **(env_overrides or {}))
    from formation_mj.rl.evaluation import as_json, evaluate

    result = as_json(evaluate(policy, env_name, episodes, seed, env_kwargs, keep_records=False))
    result.update(env=env_name, env_kwargs=env_kwargs, model=str(resolve_model_path(model_path)))
    if video is not None:
        from formation_mj.rl.evaluation import make_env, run_episode
        from formation_mj.rl.policies import from_sb3

        env = make_env(env_name, **env_kwargs)
        try:
            run_episode(from_sb3(policy, env), seed, keep_records=False, video=video)
        finally:
            env.close()
        result["video"] = str(video)
    return result
