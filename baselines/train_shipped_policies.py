#!/usr/bin/env python3
"""Train the policies shipped in assets/policies/ (what trained each one, reproducibly).

    python baselines/train_shipped_policies.py ppo_transport_nominal
    python baselines/train_shipped_policies.py ppo_transport_randomized
    python baselines/train_shipped_policies.py ppo_tracking
    python baselines/train_shipped_policies.py ppo_follow_randomized
    python baselines/train_shipped_policies.py ppo_follow_study_c
    python baselines/train_shipped_policies.py ppo_transport_nominal --timesteps 20000 --dest /tmp/p

Each run trains PPO (`formation_mj.rl.training.train_ppo`, the batched transport env with
its copies' physics in 2 threads, or Tracking-v0's vector) into ``runs/shipped/<name>/``
and copies what a user needs into ``--dest`` (default ``assets/policies/<name>/``):
``model.zip``, ``vecnormalize.pkl``, ``train_config.json``, ``learning_curve.csv`` and
``manifest.json`` (this exact command, the package versions, timesteps, wall time).

- ``ppo_transport_nominal``: transport_v0 (5 Burgers, mujoco) on nominal conditions;
- ``ppo_transport_randomized``: the same with floor friction μ drawn from [0.05, 1] and the
  battery from [35 %, 100 %] every episode (the compare grid's ranges);
- ``ppo_tracking``: Tracking-v0 (one Burger, mujoco), nominal;
- ``ppo_follow_randomized``: follow_v0 (three Burgers following a leader Burger on a random
  smooth path in seed 001's l–ψ column, mujoco), μ and the battery drawn as for transport;
- ``ppo_follow_study_c``: follow_v0 set up as seed 004 Study C (``controller="s004_fov"``:
  the hairpin corridor, one follower seeing its leader only through the field-of-view
  camera, kinematic), where the analytical s004_fov follower loses the leader and stops.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import time
from importlib.metadata import version
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout too

from formation_mj.rl.training import train_ppo  # noqa: E402

PPO = {"n_steps": 64, "batch_size": 256}
POLICIES = {
    "ppo_transport_nominal": dict(env_name="transport", n_envs=16, threads=2, total_timesteps=1_500_000,
                                  env_kwargs={}, ppo_kwargs=PPO),
    "ppo_transport_randomized": dict(env_name="transport", n_envs=16, threads=2, total_timesteps=1_500_000,
                                     env_kwargs={"randomize": {"floor_friction": [0.05, 1.0],
                                                               "voltage_scale": [0.35, 1.0]}},
                                     ppo_kwargs=PPO),
    "ppo_follow_randomized": dict(env_name="follow", n_envs=16, n_workers=0, total_timesteps=2_400_000,
                                  env_kwargs={"randomize": {"floor_friction": [0.05, 1.0],
                                                            "voltage_scale": [0.35, 1.0]}},
                                  ppo_kwargs={"n_steps": 128, "batch_size": 256}),
    "ppo_follow_study_c": dict(env_name="follow", n_envs=8, n_workers=0, total_timesteps=1_200_000,
                               env_kwargs={"controller": "s004_fov"},
                               ppo_kwargs={"n_steps": 256, "batch_size": 256}),
    "ppo_tracking": dict(env_name="tracking", n_envs=8, threads=1, total_timesteps=600_000, env_kwargs={},
                         ppo_kwargs={"n_steps": 256, "batch_size": 256}),
}
SHIPPED_FILES = ("model.zip", "vecnormalize.pkl", "train_config.json", "learning_curve.csv")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name", choices=sorted(POLICIES))
    parser.add_argument("--timesteps", type=int, default=None, help="override the total (quick checks)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--dest", default=None, help="where the shipped files go (default assets/policies/NAME)")
    args = parser.parse_args(argv)
    config = dict(POLICIES[args.name])
    if args.timesteps is not None:
        config["total_timesteps"] = args.timesteps
    run = ROOT / "runs" / "shipped" / args.name
    if run.exists():
        shutil.rmtree(run)
    start = time.perf_counter()
    train_ppo(out_dir=run, seed=args.seed, normalize=True, progress=False, **config)
    wall = time.perf_counter() - start
    dest = Path(args.dest) if args.dest else ROOT / "assets" / "policies" / args.name
    dest.mkdir(parents=True, exist_ok=True)
    for name in SHIPPED_FILES:
        shutil.copy2(run / name, dest / name)
    manifest = {
        "name": args.name,
        "command": " ".join(["python", "baselines/train_shipped_policies.py", *(argv or sys.argv[1:])]),
        "config": {k: v for k, v in config.items()}, "seed": args.seed, "normalize": True,
        "wall_time_s": round(wall, 1),
        "machine": f"{platform.machine()}, Python {platform.python_version()}",
        "versions": {p: version(p) for p in ("mujoco", "gymnasium", "pettingzoo", "stable_baselines3",
                                             "torch", "numpy")},
    }
    (dest / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    print(f"{args.name}: {config['total_timesteps']} timesteps in {wall:.0f} s -> {dest}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
