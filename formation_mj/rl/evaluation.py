"""Evaluate a policy for K seeded episodes with the metrics of scenario runs.

``evaluate(policy, env, episodes=K, seed=S)`` runs K episodes, episode j reset with seed
S + j, and returns per-episode and aggregated results. For every episode it records the
arrays of a scenario run (`formation_mj.pipeline.runner`'s layout, T = steps taken, N = robots),
read from the env's simulator ``env.sim`` — the truth, whatever the policy observes:

- state at t_k, before step k: ``t`` [T] s (``infos[agent]["t"]``), ``pose`` [T,N,3],
  ``vel`` [T,N,2], ``wheel_speed`` [T,N,2], ``target`` [T,N,2] (each robot's formation place
  B_i(t_k) of the env's formation around the leader riding on the reference; for
  Tracking-v0 the reference point), ``cmd`` [T,N,2] the policy's (v, ω) before scaling and
  clipping (``policy.last_command``); with a box: ``payload_pose`` [T,7],
  ``payload_tilt`` [T], ``payload_contact`` [T,N];
- what the motors did during step k: ``voltage``, ``torque``, ``saturated``, ``slip``
  [T,N,2];
- beyond the runner's layout: ``action`` [T,N,2] (what the env was given), ``reward`` [T],
  and the state after the last step ``final_t``, ``final_pose`` [N,3],
  ``final_payload_pose`` [7], ``final_payload_tilt`` (an episode that ends on a drop ends
  in that state).

Metrics are `formation_mj.pipeline.metrics.compute_metrics` of those records (per robot max and RMS
position error over the last half, settling time, saturated fraction, max |v|, |ω|, ...);
the payload's (``payload_dropped``, ``payload_drop_time``, ...) come from
`formation_mj.pipeline.metrics.payload_metrics` over the records *and* the final state, so that a
drop that ended the episode counts, at the time the env saw it. Added per episode:
``return`` (the team reward summed over the steps, counted once), ``length`` (steps),
``terminated``, ``truncated``, ``diverged`` (the simulator's reason, or None) and ``end``
(what ended it: ``truncated``, ``diverged`` (the final state is then the last recorded
one), ``payload_dropped``, ``collision``, ``flipped``, ``max_distance`` (Tracking-v0), ``terminated``
(another reason) or ``max_steps``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from formation_mj.envs import TRACKING_ID
from formation_mj.errors import ConfigError
from formation_mj.pipeline.metrics import compute_metrics, payload_metrics
from formation_mj.pipeline.recorder import Recorder, read_motors, read_state
from formation_mj.rl.policies import Policy, TaskView, from_sb3, make

ENV_NAMES = ("transport", "tracking", "follow")  # the tasks train, evaluate and compare know


def make_env(env_name: str, **env_kwargs: Any):
    """``"transport"``: transport_v0's parallel env; ``"tracking"``: ``gymnasium.make`` of
    Tracking-v0 (with its TimeLimit); ``"follow"``: follow_v0's parallel env."""
    if env_name == "transport":
        from formation_mj.envs import transport_v0

        return transport_v0.parallel_env(**env_kwargs)
    if env_name == "tracking":
        import gymnasium  # the id is registered by importing formation_mj

        return gymnasium.make(TRACKING_ID, **env_kwargs)
    if env_name == "follow":
        from formation_mj.envs import follow_v0

        return follow_v0.parallel_env(**env_kwargs)
    raise ConfigError("env", f"{env_name!r} is not one of {', '.join(ENV_NAMES)}")


def env_effects(env_name: str) -> tuple[str, ...]:
    """The effects (`formation_mj.control.effects`) the env ``env_name`` models."""
    if env_name == "transport":
        from formation_mj.envs.transport_task import EFFECTS
    elif env_name == "tracking":
        from formation_mj.envs.tracking_v0 import EFFECTS
    elif env_name == "follow":
        from formation_mj.envs.follow_task import EFFECTS
    else:
        raise ConfigError("env", f"{env_name!r} is not one of {', '.join(ENV_NAMES)}")
    return EFFECTS


def _resolve(policy, env, env_kwargs, policy_kwargs, deterministic):
    """(env, policy, whether we own the env)."""
    if policy_kwargs and not isinstance(policy, str):
        raise ConfigError("policy_kwargs", "only for a controller name")
    if isinstance(policy, Policy):
        if env is not None and env is not policy.env:
            raise ConfigError("env", "a Policy acts in the env it was made for: pass env=None "
                                     "(or that env), or pass a factory env -> Policy")
        if env_kwargs:
            raise ConfigError("env_kwargs", "a Policy's env is already built; pass a factory instead")
        return policy.env, policy, False
    if env is None:
        raise ConfigError("env", f"give the env ({', '.join(ENV_NAMES)} or a factory)")
    if isinstance(env, str):
        built, owned = make_env(env, **dict(env_kwargs or {})), True
    elif callable(env) and not hasattr(env, "reset"):
        built, owned = env(**dict(env_kwargs or {})), True
    else:
        if env_kwargs:
            raise ConfigError("env_kwargs", "the env is already built")
        built, owned = env, False
    if isinstance(policy, str):
        bound = make(policy, built, **dict(policy_kwargs or {}))
    elif callable(getattr(policy, "predict", None)):
        bound = from_sb3(policy, built, deterministic=deterministic)
    elif callable(policy):
        bound = policy(built)
        if not isinstance(bound, Policy):
            raise TypeError(f"the policy factory returned {type(bound).__name__}, not a Policy")
    else:
        raise TypeError(f"cannot evaluate {type(policy).__name__}: give a Policy, a controller "
                        "name, an SB3 model or a factory env -> Policy")
    return built, bound, owned


def _agent_rows(values: Mapping[str, Any], task: TaskView, n_robots: int) -> dict[str, Any]:
    """``values`` with every per-robot array ([n_robots, …]) cut to the agents' robots
    (follow_v0's leader robot is the env's, not the policy's)."""
    rows = task.agent_robots
    if len(rows) == n_robots:
        return dict(values)
    return {k: (v[rows] if isinstance(v, np.ndarray) and v.ndim and len(v) == n_robots else v)
            for k, v in values.items()}


def _final_state(records: dict[str, np.ndarray], sim, t_final: float,
                 diverged: bool, rows=slice(None)) -> dict[str, np.ndarray]:
    """The records plus the state after the last step (``final_*``). After a divergence the
    simulator's state means nothing: the final state is then the last one recorded."""
    if diverged:
        records["final_t"] = np.array(records["t"][-1])
        records["final_pose"] = records["pose"][-1].copy()
        if "payload_pose" in records:
            records["final_payload_pose"] = records["payload_pose"][-1].copy()
            records["final_payload_tilt"] = np.array(records["payload_tilt"][-1])
        return records
    records["final_t"] = np.array(t_final)
    records["final_pose"] = np.array(sim.robot_poses(), dtype=float)[rows]
    if "payload_pose" in records:
        records["final_payload_pose"] = np.array(sim.payload_pose(), dtype=float)
        records["final_payload_tilt"] = np.array(float(sim.payload_tilt()))
    return records


def _actions_array(task: TaskView, actions) -> np.ndarray:
    if task.multi_agent:
        return np.stack([np.asarray(actions[a], dtype=float).reshape(2) for a in task.agents])
    return np.asarray(actions, dtype=float).reshape(1, 2)


def _episode_metrics(records: Mapping[str, np.ndarray], carriers) -> dict[str, Any]:
    robot_keys = ("t", "pose", "target", "cmd", "vel", "saturated")
    metrics = compute_metrics({k: records[k] for k in robot_keys})
    if "payload_pose" in records:
        t = np.append(records["t"], records["final_t"])
        pose = np.concatenate([records["pose"], records["final_pose"][None]])
        box = np.concatenate([records["payload_pose"], records["final_payload_pose"][None]])
        tilt = np.append(records["payload_tilt"], records["final_payload_tilt"])
        metrics.update(payload_metrics(t, box, tilt, pose, carriers))
    robots = metrics["robots"]
    metrics["max_abs_v"] = max(r["max_abs_v"] for r in robots)
    metrics["max_abs_omega"] = max(r["max_abs_omega"] for r in robots)
    return metrics


def run_episode(policy: Policy, seed: int | None, max_steps: int | None = None,
                keep_records: bool = True, video: str | Path | None = None) -> dict[str, Any]:
    """One episode of ``policy`` in its env, reset with ``seed``; see the module docstring.
    With ``video``, the episode is also saved as an mp4 there (one frame per env step, played
    in real time) through the core's `formation_mj.media.video.VideoWriter`."""
    task = policy.task
    env = policy.env
    sim = task.base.sim
    observations, infos = env.reset(seed=seed)
    policy.reset(observations, infos)
    rec = Recorder()  # the runner's recorder: the same arrays as a scenario run
    writer = None
    if video is not None:
        from formation_mj.media.video import VideoWriter

        writer = VideoWriter(sim, video, fps=max(1, round(1.0 / task.dt)))
    total, steps = 0.0, 0
    terminated = truncated = False
    last_info: Mapping[str, Any] = {}
    try:
        if writer is not None:
            writer.capture()
        while True:
            t = task.time(infos)
            rec.new_row()
            rec.put("t", t)
            rec.put("target", task.targets(t))
            rec.put_all(_agent_rows(read_state(sim), task, sim.n_robots))
            actions = policy.act(observations, infos)
            sent = _actions_array(task, actions)
            cmd = (policy.last_command if policy.last_command is not None
                   else task.command_of(np.clip(sent, -1, 1)))
            observations, rewards, terms, truncs, infos = env.step(actions)
            if task.multi_agent:
                reward = float(np.mean([rewards[a] for a in task.agents]))
                terminated, truncated = any(terms.values()), any(truncs.values())
                last_info = infos[task.agents[0]]
            else:
                reward, terminated, truncated, last_info = float(rewards), bool(terms), bool(truncs), infos
            rec.put("cmd", np.array(cmd, dtype=float))
            rec.put("action", sent)
            rec.put("reward", reward)
            rec.put_all(_agent_rows(read_motors(sim), task, sim.n_robots))
            if writer is not None:
                writer.capture()
            total += reward
            steps += 1
            if terminated or truncated or (max_steps is not None and steps >= max_steps):
                break
    except BaseException:  # a full disk, a Ctrl-C: no half-written video is left
        if writer is not None:
            writer.discard()
        raise
    if writer is not None:
        writer.close()
    diverged = last_info.get("diverged")
    records = _final_state(rec.finish(), sim, task.time(infos), diverged is not None,
                           task.agent_robots)
    carriers = tuple(range(task.n)) if "payload_pose" in records else None
    metrics = _episode_metrics(records, carriers)
    if terminated:
        end = next((k for k in ("diverged", "payload_dropped", "collision", "flipped")
                    if last_info.get(k)), None)
        if end is None:
            limit = task.base.params.get("max_distance")
            far = limit is not None and last_info.get("distance", 0.0) > limit
            end = "max_distance" if far else "terminated"
    else:
        end = "truncated" if truncated else "max_steps"
    out = {"seed": seed, "return": total, "length": steps, "terminated": terminated,
           "truncated": truncated, "end": end, "diverged": diverged, "metrics": metrics}
    if keep_records:
        out["records"] = records
    return out


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def summarize(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregates over episodes: mean/std return, mean length, counts of endings, and the
    mean (and worst) of every scalar metric."""
    returns = [e["return"] for e in episodes]
    lengths = [e["length"] for e in episodes]
    metrics = [e["metrics"] for e in episodes]
    out: dict[str, Any] = {
        "episodes": len(episodes),
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_length": float(np.mean(lengths)),
        "terminated": int(sum(e["terminated"] for e in episodes)),
        "truncated": int(sum(e["truncated"] for e in episodes)),
        "returns": returns,
        "lengths": lengths,
        "ends": [e["end"] for e in episodes],
    }
    for key in ("rms_error", "max_error", "saturated_fraction", "max_abs_v", "max_abs_omega"):
        values = [m[key] for m in metrics]
        out[f"mean_{key}"] = float(np.mean(values))
        out[f"worst_{key}"] = float(np.max(values))
    settle = [m["settling_time"] for m in metrics]
    out["mean_settling_time"] = _mean(settle)
    out["never_settled"] = int(sum(s is None for s in settle))
    if all("payload_dropped" in m for m in metrics):
        dropped = [m["payload_dropped"] for m in metrics]
        out["payload_dropped"] = int(sum(dropped))
        out["payload_drop_fraction"] = float(np.mean(dropped))
        out["payload_drop_times"] = [m["payload_drop_time"] for m in metrics]
        out["worst_payload_tilt"] = float(max(m["payload_max_tilt"] for m in metrics))
    return out


def evaluate(policy, env: str | Callable[..., Any] | Any | None = None, episodes: int = 10,
             seed: int = 0, env_kwargs: Mapping[str, Any] | None = None, *,
             policy_kwargs: Mapping[str, Any] | None = None, deterministic: bool = True,
             max_steps: int | None = None, keep_records: bool = True) -> dict[str, Any]:
    """Run ``episodes`` episodes, episode j reset with seed ``seed + j``.

    Args:
        policy: a `formation_mj.rl.policies.Policy` (acts in the env it was made for: leave
            ``env`` None), a controller name (built with `formation_mj.rl.policies.make` and
            ``policy_kwargs``), an SB3 model (anything with ``predict``; `from_sb3`), or a
            factory ``env -> Policy``.
        env: ``"transport"`` / ``"tracking"`` (built with ``env_kwargs``, e.g.
            ``{"preset": "slippery+saturated"}``), a factory ``(**env_kwargs) -> env``, or
            an env.
        deterministic: for SB3 models. max_steps: stop an episode after this many steps
            (``end = "max_steps"``) — the envs end on their own.
        keep_records: keep each episode's record arrays under ``"records"``.

    Returns ``{"env", "seed", "policy_uses", "per_episode": [...], **summarize(...)}``: per
    episode ``seed``, ``return``, ``length``, ``terminated``, ``truncated``, ``end``,
    ``metrics`` (and ``records``); aggregated ``mean_return``, ``std_return``,
    ``mean_length``, ``mean_rms_error``, ``worst_max_error``, ``payload_dropped``, ...
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ConfigError("episodes", f"expected a positive integer, got {episodes!r}")
    if max_steps is not None and (not isinstance(max_steps, int) or max_steps < 1):
        raise ConfigError("max_steps", f"expected a positive integer or None, got {max_steps!r}")
    built, bound, owned = _resolve(policy, env, env_kwargs, policy_kwargs, deterministic)
    try:
        results = [run_episode(bound, int(seed) + j, max_steps, keep_records) for j in range(episodes)]
    finally:
        if owned:
            built.close()
    name = env if isinstance(env, str) else type(bound.task.base).__name__
    return {"env": name, "seed": int(seed), "policy_uses": bound.uses,
            "per_episode": results, **summarize(results)}


def _json_ready(value):
    """Records dropped and numpy scalars turned into Python ones (for ``json.dumps``)."""
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items() if k != "records"}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def as_json(result: Mapping[str, Any]) -> dict[str, Any]:
    """``evaluate``'s result without the record arrays, JSON-serializable."""
    return _json_ready(dict(result))
