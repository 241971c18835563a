"""Learning on the environments: policies (analytical controllers and SB3 models behind one
interface, `policies`), episode evaluation (`evaluation`), the parameter-sharing VecEnv
adapter for stable-baselines3 (`vec_env`) and PPO training (`training`)."""
