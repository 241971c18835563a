# BenchMARL task formation_mj/transport: N robots carry a box along a virtual leader's path.
# `threads` is the physics threads of the batch; every other key is a keyword of
# formation_mj.envs.transport_v0.parallel_env, passed through unchanged and checked by the env
# (an unknown one is refused, naming it). Add effects, rewards, robots... the same way.
threads: 1
max_cycles: 300
backend: mujoco
n_robots: 5
preset: nominal
conditions: {}
randomize: {}
