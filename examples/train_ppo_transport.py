"""Train PPO on transport_v0 (five Burgers sharing one policy) and evaluate the result.

    .venv/bin/python examples/train_ppo_transport.py [OUT]      # default runs/example_ppo

FORMATION_MJ_EXAMPLE_TIMESTEPS (default 200000: a few minutes on two cores, a policy that
has started to learn; the shipped ones took 3 M) sets the training's length (the tests set
1000). The folder gets the policy in the safe format (policy.json, policy_weights.pt,
obs_normalization.npz), learning_curve.csv and TensorBoard logs; `formation-mj train
transport` is the same from the command line.
"""

import os
import sys

from formation_mj.rl import evaluation, training

timesteps = int(os.environ.get("FORMATION_MJ_EXAMPLE_TIMESTEPS", "200000"))
out = sys.argv[1] if len(sys.argv) > 1 else "runs/example_ppo"

if __name__ == "__main__":  # the guard matters if you add worker processes (n_workers > 0)
    training.train_ppo("transport", timesteps, out, seed=0, n_envs=2, progress=False,
                       env_kwargs={"max_cycles": 100}, ppo_kwargs={"n_steps": 64, "batch_size": 64},
                       normalize=True)
    policy_source = training.load_policy(out)  # the safe format: no pickle is loaded
    result = evaluation.evaluate(policy_source, "transport", episodes=2, seed=100,
                                 env_kwargs={"max_cycles": 100})
    print(f"trained {timesteps} timesteps into {out}: mean return {result['mean_return']:.1f}, "
          f"RMS place error {result['mean_rms_error']:.3f} m")
