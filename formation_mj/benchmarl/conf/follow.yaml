# BenchMARL task formation_mj/follow: N followers keep a chain formation behind a leader robot.
# `threads` is the physics threads of the batch; every other key is a keyword of
# formation_mj.envs.follow_v0.parallel_env, passed through unchanged and checked by the env
# (an unknown one is refused, naming it). Add effects, rewards, the leader... the same way.
threads: 1
max_cycles: 300
backend: mujoco
n_followers: 3
preset: nominal
conditions: {}
randomize: {}
