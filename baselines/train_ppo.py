#!/usr/bin/env python3
"""Train PPO (stable-baselines3) on the testbed: the same as ``formation-mj train``.

    python baselines/train_ppo.py tracking --timesteps 1000000 --n-envs 4 --normalize \
        --out runs/ppo_tracking
    python baselines/train_ppo.py transport --backend kinematic --n-envs 4 --workers 2
    python baselines/train_ppo.py tracking --out runs/ppo_tracking --timesteps 2000000 --resume

Options (see ``--help``): --timesteps N (the run's total), --out DIR, --seed S, --n-envs K,
--workers W, --resume, --backend, --preset, --n-robots, --normalize, --checkpoint-every N,
--ppo JSON (PPO keywords, e.g. '{"n_steps": 512, "batch_size": 64}'), --no-progress.
The run folder gets model.zip, checkpoints/, learning_curve.csv, train_config.json and tb/
(TensorBoard: ``tensorboard --logdir DIR/tb``); see `formation_mj.rl.training.train_ppo`.
"""

import sys
from pathlib import Path

import _needs_venv  # noqa: F401  (first: one line, not a traceback, under a Python without the package)

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout too

from formation_mj.cli import main  # noqa: E402

if __name__ == "__main__":  # the guard matters: worker processes re-import this file
    raise SystemExit(main(["train", *sys.argv[1:]]))
