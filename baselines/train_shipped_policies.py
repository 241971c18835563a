#!/usr/bin/env python3
"""Train the policies shipped in assets/policies/ (what trained each one, reproducibly).

    python baselines/train_shipped_policies.py ppo_transport_nominal --seeds 0,1,2
    python baselines/train_shipped_policies.py ppo_transport_randomized --seeds 0,1,2
    python baselines/train_shipped_policies.py ppo_follow_randomized --seeds 0,1,2
    python baselines/train_shipped_policies.py ppo_tracking --seeds 0,1,2
    python baselines/train_shipped_policies.py ppo_follow_study_c --seeds 0
    python baselines/train_shipped_policies.py ppo_transport_nominal --seeds 0 --timesteps 20000 --dest /tmp/p

Every shipped policy is a family of training seeds: each seed trains PPO
(`formation_mj.rl.training.train_ppo`, observations and rewards normalized) into
``runs/shipped/<name>/seed_<s>/`` — resumed from its latest checkpoint when one is there (an
interrupted training loses at most ``checkpoint_every`` timesteps; ``--fresh`` starts over) —
and what a user needs is copied into ``--dest`` (default ``assets/policies/<name>/``) under
``seed_<s>/``: the policy in the safe format (``policy.json``, ``policy_weights.pt``,
``obs_normalization.npz``: no pickle, `formation_mj.rl.policy_files`), ``train_config.json``
(with the physics step it trained on), ``learning_curve.csv`` and ``manifest.json`` (this exact
command, the package versions, timesteps, wall time, the final mean return). SB3's
``model.zip`` and ``vecnormalize.pkl`` stay in the run folder (``--resume`` and ``evaluate
--allow-pickle`` read them). ``--ship-only`` copies finished runs without training.

The rewards are the envs' defaults, energy and action-rate terms included (``w_energy`` = 2
per joule, ``w_action_rate`` = 0.05), on the envs' 10 ms physics:

- ``ppo_transport_nominal``: transport_v0 (5 Burgers, mujoco) on nominal conditions;
- ``ppo_transport_randomized``: the same with everything the comparison grid can vary drawn
  every episode: floor friction μ ∈ [0.05, 1], battery ∈ [35 %, 100 %], payload ∈ [1, 10] kg,
  castor friction ∈ [0.02, 0.5], sensor noise ∈ [0, 0.05], command delay ∈ [0, 0.3] s (0 to 3
  control steps) and command loss ∈ [0, 0.5];
- ``ppo_follow_randomized``: follow_v0 (three Burgers following a leader Burger on a random
  smooth path in seed 001's l–ψ column, mujoco), μ and the battery drawn as for transport;
- ``ppo_tracking``: Tracking-v0 (one Burger, mujoco), nominal;
- ``ppo_follow_study_c``: follow_v0 set up as seed 004 Study C (``controller="s004_fov"``:
  the hairpin corridor, one follower seeing its leader only through the field-of-view
  camera, kinematic), where the analytical s004_fov follower loses the leader and stops.
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
import shutil
import sys
import time
from importlib.metadata import version
from pathlib import Path

import _needs_venv  # noqa: F401  (first: one line, not a traceback, under a Python without the package)

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout too

from formation_mj.rl.policy_files import is_safe  # noqa: E402
from formation_mj.rl.training import convert_to_safe, latest_checkpoint, train_ppo  # noqa: E402

PPO = {"n_steps": 64, "batch_size": 256}
RANDOMIZE_TRANSPORT = {"floor_friction": [0.05, 1.0], "voltage_scale": [0.35, 1.0],
                       "payload_mass": [1.0, 10.0], "castor_friction": [0.02, 0.5],
                       "sensor_noise": [0.0, 0.05], "command_delay": [0.0, 0.3], "command_loss": [0.0, 0.5]}
POLICIES = {
    "ppo_transport_nominal": dict(env_name="transport", n_envs=16, threads=1, total_timesteps=3_000_000,
                                  env_kwargs={}, ppo_kwargs=PPO),
    "ppo_transport_randomized": dict(env_name="transport", n_envs=16, threads=1, total_timesteps=3_000_000,
                                     env_kwargs={"randomize": RANDOMIZE_TRANSPORT}, ppo_kwargs=PPO),
    "ppo_follow_randomized": dict(env_name="follow", n_envs=16, n_workers=0, total_timesteps=1_200_000,
                                  env_kwargs={"randomize": {"floor_friction": [0.05, 1.0],
                                                            "voltage_scale": [0.35, 1.0]}},
                                  ppo_kwargs={"n_steps": 128, "batch_size": 256}),
    "ppo_follow_study_c": dict(env_name="follow", n_envs=8, n_workers=0, total_timesteps=1_200_000,
                               env_kwargs={"controller": "s004_fov"},
                               ppo_kwargs={"n_steps": 256, "batch_size": 256}),
    "ppo_tracking": dict(env_name="tracking", n_envs=8, threads=1, total_timesteps=600_000, env_kwargs={},
                         ppo_kwargs={"n_steps": 256, "batch_size": 256}),
}
# what is shipped: the safe format (no pickle, formation_mj.rl.policy_files) and the records;
# SB3's model.zip and vecnormalize.pkl stay in the run folder
SHIPPED_FILES = ("policy.json", "policy_weights.pt", "obs_normalization.npz", "train_config.json",
                 "learning_curve.csv")


def _final_return(curve: Path) -> float | None:
    try:
        rows = list(csv.DictReader(curve.open()))
        tail = rows[-max(1, len(rows) // 10):]  # the last tenth of the rollouts
        return round(sum(float(r["mean_return"]) for r in tail) / len(tail), 2)
    except (OSError, KeyError, ValueError, ZeroDivisionError):
        return None


def train_seed(name: str, seed: int, config: dict, dest: Path, command: str, fresh: bool,
               ship_only: bool = False) -> float:
    run = ROOT / "runs" / "shipped" / name / f"seed_{seed}"
    stamp = run / "wall_time_s.json"
    if ship_only:  # a finished run: (convert and) copy it
        wall, earlier = 0.0, float(json.loads(stamp.read_text()).get("wall_time_s", 0.0))
    else:
        if fresh and run.exists():
            shutil.rmtree(run)
        resume = latest_checkpoint(run) is not None
        start = time.perf_counter()
        train_ppo(out_dir=run, seed=seed, normalize=True, progress=False, resume=resume, **config)
        wall = time.perf_counter() - start
        earlier = 0.0
        if resume and stamp.exists():  # the time an interrupted run had already spent
            earlier = float(json.loads(stamp.read_text()).get("wall_time_s", 0.0))
        stamp.write_text(json.dumps({"wall_time_s": earlier + wall}) + "\n")
    if not is_safe(run):  # a run of an older train_ppo: its own SB3 files, converted here
        convert_to_safe(run / "model.zip", allow_pickle=True)
    target = dest / f"seed_{seed}"
    target.mkdir(parents=True, exist_ok=True)
    for file in ("model.zip", "vecnormalize.pkl"):  # an earlier layout's pickles go
        (target / file).unlink(missing_ok=True)
    for file in SHIPPED_FILES:
        shutil.copy2(run / file, target / file)
    manifest = {
        "name": name, "seed": seed, "command": command,
        "config": {k: v for k, v in config.items()}, "normalize": True,
        "wall_time_s": round(earlier + wall, 1),
        "final_mean_return": _final_return(run / "learning_curve.csv"),
        "machine": f"{platform.machine()}, Python {platform.python_version()}",
        "versions": {p: version(p) for p in ("formation-mj", "mujoco", "gymnasium", "pettingzoo",
                                             "stable_baselines3", "torch", "numpy")},
    }
    (target / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return earlier + wall


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name", choices=sorted(POLICIES))
    parser.add_argument("--seeds", default="0,1,2", help="training seeds, comma-separated (default: 0,1,2)")
    parser.add_argument("--timesteps", type=int, default=None, help="override the total (quick checks)")
    parser.add_argument("--dest", default=None,
                        help="where the shipped files go (default assets/policies/NAME)")
    parser.add_argument("--fresh", action="store_true", help="start over instead of resuming a checkpoint")
    parser.add_argument("--ship-only", action="store_true",
                        help="train nothing: copy the finished runs in runs/shipped/NAME/ into --dest")
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    config = dict(POLICIES[args.name])
    if args.timesteps is not None:
        config["total_timesteps"] = args.timesteps
    dest = Path(args.dest) if args.dest else ROOT / "assets" / "policies" / args.name
    given = [a for a in (argv if argv is not None else sys.argv[1:]) if a != "--ship-only"]
    command = " ".join(["python", "baselines/train_shipped_policies.py", *given])  # what trained it
    for seed in seeds:
        wall = train_seed(args.name, seed, config, dest, command, args.fresh, args.ship_only)
        print(f"{args.name} seed {seed}: {config['total_timesteps']} timesteps in {wall:.0f} s -> "
              f"{dest / f'seed_{seed}'}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
