"""Evaluate and render your own policy: a hand-written proportional law on each robot's own
observation in transport_v0, scored like every other contestant, and one episode on video.

    .venv/bin/python examples/evaluate_own_policy.py [VIDEO]   # default runs/example_own_policy.mp4

FORMATION_MJ_EXAMPLE_STEPS (default 300, a full episode) caps each episode (the tests set 20).
"""

import os
import sys

import numpy as np

from formation_mj.envs import transport_v0
from formation_mj.rl import evaluation, policies

steps = int(os.environ.get("FORMATION_MJ_EXAMPLE_STEPS", "300"))
video = sys.argv[1] if len(sys.argv) > 1 else "runs/example_own_policy.mp4"


class TowardsMyPlace(policies.Policy):
    """Drive towards the own formation place: v ∝ its distance ahead, ω ∝ its bearing."""

    uses = "own observation: place_error (robot frame)"

    def reset(self, observations, infos):
        self._was_reset = True
        self.error = self.env.observation_layout.slice("place_error")  # the env's own layout

    def act(self, observations, infos):
        self._require_reset()
        actions = {}
        for agent, obs in observations.items():
            ex, ey = obs[self.error]                        # [m], x ahead, y left
            actions[agent] = np.clip([2.0 * ex, 3.0 * np.arctan2(ey, max(ex, 0.05))],
                                     -1.0, 1.0).astype(np.float32)
        return actions


env = transport_v0.parallel_env(preset="slippery", render_mode="rgb_array")
policy = TowardsMyPlace(env)
result = evaluation.evaluate(policy, episodes=2, seed=0, max_steps=steps)
print(f"own policy: mean return {result['mean_return']:.1f}, "
      f"RMS place error {result['mean_rms_error']:.3f} m, ends {[e['end'] for e in result['per_episode']]}")

os.makedirs(os.path.dirname(video) or ".", exist_ok=True)
episode = evaluation.run_episode(policy, seed=0, max_steps=steps, keep_records=False, video=video)
print(f"wrote {video}: {episode['length']} steps")
