"""Trained policies as data: saved and loaded without unpickling anything.

An SB3 ``model.zip`` holds cloudpickled entries (``:serialized:``) that ``PPO.load`` unpickles,
and VecNormalize's statistics are a pickle: loading either runs whatever code the file
carries. A policy a user is handed is loaded from the **safe format** instead, three files in
its folder:

- ``policy.json`` — the format tag, the algorithm and policy class, the network's architecture
  (``net_arch``, activation), the observation and action spaces (bounds, shape, dtype), the
  task and env keywords it was trained with, and the package versions;
- ``policy_weights.pt`` — the policy's ``state_dict``: tensors only, read with
  ``torch.load(weights_only=True)`` (PyTorch's restricted loader: tensors and plain
  containers, nothing callable);
- ``obs_normalization.npz`` — the observation statistics it acts with (``mean``, ``var``,
  ``clip_obs``, ``epsilon``), read with ``numpy.load(allow_pickle=False)``; absent when the
  policy was trained without normalization.

`save_safe` writes them (``train`` does, beside its SB3 files); `load_safe` rebuilds SB3's
``ActorCriticPolicy`` from the JSON and loads the weights into it, so the loaded policy acts
bit for bit as ``PPO.load`` of the same run would (tests/test_policy_files.py). Every field is
checked: a malformed file is a `ConfigError` naming the file and the field.

A second policy class, ``TanhGaussianMlp``, is an actor trained elsewhere (BenchMARL's MAPPO
and IPPO: `formation_mj.benchmarl.export`): an MLP whose last layer gives a Gaussian's
location and scale per action, squashed by tanh. `save_tanh_mlp` writes it, `load_safe` loads
it as a `TanhMlpPolicy` in plain torch (no BenchMARL, no SB3 needed), acting with tanh(loc).
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from formation_mj.errors import ConfigError, as_disk_full
from formation_mj.pipeline.output import written_aside
from formation_mj.versions import package_versions

FORMAT = "formation_mj.policy/1"
SAFE_FILE = "policy.json"
WEIGHTS_FILE = "policy_weights.pt"
STATS_FILE = "obs_normalization.npz"
SAFE_FILES = (SAFE_FILE, WEIGHTS_FILE, STATS_FILE)
MAX_JSON = 1 << 22  # [bytes]: a policy's description is a few kB (bounds of a few hundred numbers)
MAX_WEIGHTS = 1 << 28  # [bytes]: the shipped MLPs are ~50 kB
ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "SiLU", "GELU")
SB3_CLASS = "ActorCriticPolicy"
TANH_MLP_CLASS = "TanhGaussianMlp"


def _space_json(space) -> dict[str, Any]:
    return {"low": np.asarray(space.low, dtype=float).tolist(),
            "high": np.asarray(space.high, dtype=float).tolist(),
            "shape": list(space.shape), "dtype": str(space.dtype)}


def save_safe(model, folder: str | Path, *, obs_rms=None, clip_obs: float | None = None,
              epsilon: float | None = None, config: Mapping[str, Any] | None = None) -> list[Path]:
    """Write ``model``'s policy (an SB3 PPO with an ``MlpPolicy``) into ``folder`` in the safe
    format, with its observation statistics (``obs_rms``: ``mean``, ``var``) when given and
    the training ``config`` (task, env keywords) in the JSON. Returns the paths written."""
    policy = model.policy
    params = policy._get_constructor_parameters()
    activation = params["activation_fn"].__name__
    if activation not in ACTIVATIONS:
        raise ConfigError("policy",
                          f"activation {activation} cannot be saved; allowed: {', '.join(ACTIVATIONS)}")
    if params.get("use_sde") or params.get("squash_output"):
        raise ConfigError("policy", "gSDE / squashed policies are not in the safe format")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    description = {
        "format": FORMAT, "algorithm": type(model).__name__, "policy_class": type(policy).__name__,
        "net_arch": params["net_arch"], "activation_fn": activation,
        "log_std_init": float(params.get("log_std_init", 0.0)),
        "normalize_images": bool(params.get("normalize_images", True)),
        "observation_space": _space_json(policy.observation_space),
        "action_space": _space_json(policy.action_space),
        "normalized_observations": obs_rms is not None,
        "task": dict(config or {}).get("env_name"), "env_kwargs": dict(config or {}).get("env_kwargs", {}),
        "versions": package_versions(),
    }
    def write_stats(stats: Path) -> None:
        np.savez(stats, mean=np.asarray(obs_rms.mean, dtype=np.float64),
                 var=np.asarray(obs_rms.var, dtype=np.float64),
                 clip_obs=np.float64(clip_obs), epsilon=np.float64(epsilon))

    return _write_safe(folder, description, policy.state_dict(), write_stats if obs_rms is not None else None)


def _write_safe(folder: Path, description: Mapping[str, Any], weights: Mapping[str, Any],
                write_stats=None) -> list[Path]:
    """The safe format's files: the tensors ``weights``, the statistics ``write_stats(path)``
    writes (none: the file is removed), then the description. Returns the paths written."""
    import torch

    # each file whole or not at all (written aside, renamed), the description last: a folder
    # counts as a policy (`is_safe`) only once its weights are there
    paths = [folder / SAFE_FILE, folder / WEIGHTS_FILE]
    with written_aside(paths[1]) as partial:
        try:
            torch.save({k: v.detach().cpu().clone() for k, v in weights.items()}, partial)
        except RuntimeError as err:  # torch's writer says "unexpected pos" on a full disk
            failure = as_disk_full(err, partial)
            if failure is err:
                raise
            raise failure from err
    stats = folder / STATS_FILE
    if write_stats is not None:
        with written_aside(stats) as partial:
            write_stats(partial)
        paths.append(stats)
    else:
        stats.unlink(missing_ok=True)
    with written_aside(paths[0]) as partial:
        partial.write_text(json.dumps(description, indent=2) + "\n")
    return paths


def save_tanh_mlp(folder: str | Path, weights: Mapping[str, Any], *, net_arch: list[int], activation: str,
                  observation_space, action_space, algorithm: str, library: str,
                  config: Mapping[str, Any] | None = None) -> list[Path]:
    """Write a ``TanhGaussianMlp`` actor into ``folder`` in the safe format: ``weights`` are
    the ``torch.nn.Sequential`` state dict of Linear layers (``"0.weight"``, ``"0.bias"``,
    ``"2.weight"`` …) with ``activation`` between them, hidden sizes ``net_arch``, the last
    layer giving 2 × the action size (location, then scale). ``config``: the task and env
    keywords (``env_name``, ``env_kwargs``), as for `save_safe`."""
    if activation not in ACTIVATIONS:
        raise ConfigError("policy",
                          f"activation {activation} cannot be saved; allowed: {', '.join(ACTIVATIONS)}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    description = {
        "format": FORMAT, "algorithm": algorithm, "library": library, "policy_class": TANH_MLP_CLASS,
        "net_arch": list(net_arch), "activation_fn": activation,
        "observation_space": _space_json(observation_space), "action_space": _space_json(action_space),
        "normalized_observations": False,
        "task": dict(config or {}).get("env_name"), "env_kwargs": dict(config or {}).get("env_kwargs", {}),
        "versions": package_versions(),
    }
    return _write_safe(folder, description, weights)


def is_safe(folder: str | Path) -> bool:
    """Whether ``folder`` holds a policy in the safe format."""
    folder = Path(folder)
    return (folder / SAFE_FILE).is_file() and (folder / WEIGHTS_FILE).is_file()


def _read_json(path: Path) -> dict[str, Any]:
    try:
        if not path.is_file():
            raise ConfigError(str(path), "not a regular file")
        if path.stat().st_size > MAX_JSON:
            raise ConfigError(str(path), f"larger than {MAX_JSON} bytes: not a policy description")
        value = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as err:
        raise ConfigError(str(path), f"cannot read ({err.strerror})") from None
    except (UnicodeDecodeError, ValueError) as err:
        raise ConfigError(str(path), f"not JSON ({err})") from None
    if not isinstance(value, dict):
        raise ConfigError(str(path), "expected a JSON object")
    return value


def check_train_config(value: Any, where: str) -> dict[str, Any]:
    """``value`` (a ``train_config.json``, or the task and keywords of a ``policy.json``) as
    the dict the loaders use: a JSON object whose ``env_name`` (when given) is a task name
    and whose ``env_kwargs`` (when given) is an object of keywords; `ConfigError` naming
    ``where`` and the field otherwise."""
    if not isinstance(value, dict):
        raise ConfigError(where, "expected a JSON object with env_name and an env_kwargs object")
    name = value.get("env_name")
    if name is not None and not isinstance(name, str):
        raise ConfigError(f"{where}: env_name", f"expected a task name (a string), got {name!r}")
    kwargs = value.get("env_kwargs", {})
    if not isinstance(kwargs, dict) or not all(isinstance(k, str) for k in kwargs):
        raise ConfigError(f"{where}: env_kwargs", f"expected a JSON object of env keywords, got {kwargs!r}")
    return value


def _field(table: Mapping[str, Any], key: str, kinds, where: str):
    if key not in table:
        raise ConfigError(f"{where}: {key}", "missing")
    value = table[key]
    if isinstance(value, bool) and bool not in (kinds if isinstance(kinds, tuple) else (kinds,)):
        raise ConfigError(f"{where}: {key}", f"expected {kinds}, got {value!r}")
    if not isinstance(value, kinds):
        raise ConfigError(f"{where}: {key}", f"expected {getattr(kinds, '__name__', kinds)}, got {value!r}")
    return value


def _space(table: Any, where: str):
    import gymnasium

    if not isinstance(table, dict):
        raise ConfigError(where, "expected an object with low, high, shape, dtype")
    shape = _field(table, "shape", list, where)
    if not shape or not all(isinstance(x, int) and not isinstance(x, bool) and 0 < x <= 10_000
                            for x in shape):
        raise ConfigError(f"{where}: shape", f"expected positive integers, got {shape!r}")
    if table.get("dtype") != "float32":
        raise ConfigError(f"{where}: dtype", f"expected 'float32', got {table.get('dtype')!r}")
    bounds = []
    for key in ("low", "high"):
        values = _field(table, key, list, where)
        try:
            array = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: {key}", "expected numbers") from None
        if array.shape != tuple(shape) or np.isnan(array).any():
            raise ConfigError(f"{where}: {key}", f"expected {shape} numbers, got shape {array.shape}")
        bounds.append(array.astype(np.float32))
    if not (bounds[0] <= bounds[1]).all():
        raise ConfigError(where, "low above high")
    return gymnasium.spaces.Box(bounds[0], bounds[1], dtype=np.float32)


def _sizes(x) -> bool:
    return isinstance(x, list) and all(isinstance(n, int) and not isinstance(n, bool) and 0 < n <= 4096
                                       for n in x)


def _activation(table: Mapping[str, Any], where: str) -> str:
    activation = _field(table, "activation_fn", str, where)
    if activation not in ACTIVATIONS:
        raise ConfigError(f"{where}: activation_fn", f"{activation!r}; allowed: {', '.join(ACTIVATIONS)}")
    return activation


def _load_weights(weights_path: Path, module) -> None:
    """``policy_weights.pt`` into ``module``: tensors only (torch's restricted loader), the
    names and shapes of ``module``'s state dict, finite; `ConfigError` naming the file (and the
    tensor) otherwise."""
    import torch

    try:
        if weights_path.stat().st_size > MAX_WEIGHTS:
            raise ConfigError(str(weights_path), f"larger than {MAX_WEIGHTS} bytes")
        with warnings.catch_warnings():  # a pickle in its place is refused below, in one line
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            weights = torch.load(weights_path, map_location="cpu", weights_only=True)
    except ConfigError:
        raise
    except Exception as err:  # noqa: BLE001 — torch's restricted loader refuses anything but tensors
        raise ConfigError(str(weights_path), f"not a tensor file ({type(err).__name__}: "
                                             f"{str(err).splitlines()[0] if str(err) else ''})") from None
    expected = module.state_dict()
    if not isinstance(weights, dict) or set(weights) != set(expected):
        raise ConfigError(str(weights_path),
                          f"expected the tensors {sorted(expected)}, got "
                          f"{sorted(weights) if isinstance(weights, dict) else type(weights).__name__}")
    for key, value in weights.items():
        if not isinstance(value, torch.Tensor) or tuple(value.shape) != tuple(expected[key].shape):
            raise ConfigError(f"{weights_path}: {key}",
                              f"expected a tensor of shape {tuple(expected[key].shape)}")
        if not torch.isfinite(value).all():
            raise ConfigError(f"{weights_path}: {key}", "holds NaN or infinite values")
    module.load_state_dict(weights, strict=True)


def load_safe(folder: str | Path):
    """The policy in ``folder`` (safe format): SB3's ``ActorCriticPolicy`` with its weights,
    behind its observation statistics (`NormalizedPolicy`) when it has them, or a
    `TanhMlpPolicy` (``TanhGaussianMlp``); each has ``predict(obs, deterministic=True)``.
    Nothing is unpickled."""
    folder = Path(folder)
    path = folder / SAFE_FILE
    where = str(path)
    table = _read_json(path)
    if table.get("format") != FORMAT:
        raise ConfigError(f"{where}: format", f"expected {FORMAT!r}, got {table.get('format')!r}")
    policy_class = table.get("policy_class")
    if policy_class == SB3_CLASS:
        out = _load_sb3(folder, table, where)
    elif policy_class == TANH_MLP_CLASS:
        out = _load_tanh_mlp(folder, table, where)
    else:
        raise ConfigError(f"{where}: policy_class", f"expected {SB3_CLASS!r} or {TANH_MLP_CLASS!r}, "
                                                    f"got {policy_class!r}")
    task = {"env_name": table.get("task"), "env_kwargs": table.get("env_kwargs") or {}}
    out.train_config = check_train_config(task, str(folder / SAFE_FILE))
    out.safe_format = True
    return out


def _load_sb3(folder: Path, table: Mapping[str, Any], where: str):
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    activation = _activation(table, where)
    arch = table.get("net_arch")
    if not (_sizes(arch) or (isinstance(arch, dict) and set(arch) == {"pi", "vf"}
                             and all(map(_sizes, arch.values())))):
        raise ConfigError(f"{where}: net_arch",
                          f"expected {{'pi': [sizes], 'vf': [sizes]}} or [sizes], got {arch!r}")
    log_std = _field(table, "log_std_init", (int, float), where)
    if not math.isfinite(log_std):
        raise ConfigError(f"{where}: log_std_init", "expected a finite number")
    observation_space = _space(table.get("observation_space"), f"{where}: observation_space")
    action_space = _space(table.get("action_space"), f"{where}: action_space")
    normalized = _field(table, "normalized_observations", bool, where)
    policy = ActorCriticPolicy(observation_space, action_space, lambda _: 0.0, net_arch=arch,
                               activation_fn=getattr(torch.nn, activation), log_std_init=float(log_std),
                               ortho_init=False, normalize_images=bool(table.get("normalize_images", True)))
    _load_weights(folder / WEIGHTS_FILE, policy)
    policy.set_training_mode(False)
    out: Any = policy
    if normalized:
        stats = _read_stats(folder / STATS_FILE, observation_space.shape)
        out = NormalizedPolicy(policy, ObservationStatistics(stats["mean"], stats["var"]),
                               float(stats["clip_obs"]), float(stats["epsilon"]))
    return out


def tanh_mlp(n_obs: int, net_arch: list[int], n_actions: int, activation: str):
    """The ``torch.nn.Sequential`` of a ``TanhGaussianMlp``: Linear layers of ``net_arch``
    with ``activation`` between them, the last giving 2 × ``n_actions`` (location, scale)."""
    import torch

    sizes = [n_obs, *net_arch, 2 * n_actions]
    layers: list[Any] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(torch.nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(getattr(torch.nn, activation)())
    return torch.nn.Sequential(*layers)


def _load_tanh_mlp(folder: Path, table: Mapping[str, Any], where: str) -> TanhMlpPolicy:
    activation = _activation(table, where)
    arch: Any = table.get("net_arch")
    if not _sizes(arch):
        raise ConfigError(f"{where}: net_arch", f"expected [sizes] of the hidden layers, got {arch!r}")
    observation_space = _space(table.get("observation_space"), f"{where}: observation_space")
    action_space = _space(table.get("action_space"), f"{where}: action_space")
    if len(observation_space.shape) != 1 or len(action_space.shape) != 1:
        raise ConfigError(where, "a TanhGaussianMlp has flat observation and action spaces")
    if _field(table, "normalized_observations", bool, where):
        raise ConfigError(f"{where}: normalized_observations", "a TanhGaussianMlp is saved without "
                                                               "observation statistics (false)")
    net = tanh_mlp(observation_space.shape[0], arch, action_space.shape[0], activation)
    _load_weights(folder / WEIGHTS_FILE, net)
    net.eval()
    return TanhMlpPolicy(net, observation_space, action_space)


class TanhMlpPolicy:
    """A ``TanhGaussianMlp`` actor (BenchMARL's MAPPO/IPPO policy with a tanh-squashed Gaussian)
    with the ``predict`` of an SB3 model: observations [n, obs] (or [obs]) → actions
    tanh(location) in [-1, 1] (what BenchMARL's deterministic evaluation takes), ``None``."""

    def __init__(self, net, observation_space, action_space):
        self.net = net
        self.observation_space = observation_space
        self.action_space = action_space

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        import torch

        if not deterministic:
            raise ValueError("a TanhGaussianMlp acts deterministically (tanh of its location); "
                             "sampling is BenchMARL's, during training")
        obs = np.asarray(observation, dtype=np.float32)
        with torch.no_grad():
            out = self.net(torch.as_tensor(obs.reshape(-1, obs.shape[-1])))
        n = self.action_space.shape[0]
        actions = torch.tanh(out[:, :n]).numpy().reshape(*obs.shape[:-1], n)
        return actions, None


@dataclass(frozen=True)
class ObservationStatistics:
    """Observation mean and variance, what `NormalizedPolicy` normalizes with (VecNormalize's
    ``obs_rms`` has the same two attributes)."""

    mean: np.ndarray
    var: np.ndarray


class NormalizedPolicy:
    """An SB3 model behind the VecNormalize observation statistics it was trained with; has
    the ``predict`` of an SB3 model."""

    def __init__(self, model, obs_rms, clip_obs: float, epsilon: float):
        self.model = model
        self.obs_rms = obs_rms
        self.clip_obs = clip_obs
        self.epsilon = epsilon
        self.observation_space = model.observation_space
        self.action_space = model.action_space

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon),
                       -self.clip_obs, self.clip_obs).astype(np.float32)

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        return self.model.predict(self.normalize(np.asarray(observation)), state, episode_start,
                                  deterministic)


def _read_stats(path: Path, shape) -> dict[str, np.ndarray]:
    where = str(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            stats = {k: np.array(data[k]) for k in data.files}
    except FileNotFoundError:
        raise ConfigError(where, "missing: policy.json says the observations are normalized") from None
    except (OSError, ValueError, EOFError) as err:
        raise ConfigError(where, f"not a numpy .npz of arrays ({err})") from None
    for key, want in (("mean", tuple(shape)), ("var", tuple(shape)), ("clip_obs", ()), ("epsilon", ())):
        if key not in stats:
            raise ConfigError(f"{where}: {key}", "missing")
        value = stats[key]
        if value.dtype.kind != "f" or value.shape != want or not np.isfinite(value).all():
            raise ConfigError(f"{where}: {key}", f"expected finite floats of shape {want}")
    if (stats["var"] < 0).any() or stats["clip_obs"] <= 0 or stats["epsilon"] <= 0:
        raise ConfigError(where, "var must be >= 0, clip_obs and epsilon > 0")
    return stats
