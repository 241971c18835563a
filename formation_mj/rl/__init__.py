"""Learning on the environments: policies (analytical controllers and SB3 models behind one
interface, `policies`), episode evaluation (`evaluation`), the parameter-sharing VecEnv
adapter for stable-baselines3 (`vec_env`), PPO training (`training`) and trained policies
saved and loaded as data (`policy_files`). Studies over many runs — the comparison, tuning,
the gap table — are `formation_mj.studies`."""
