"""Gymnasium and PettingZoo environments on the physics core.

- ``gymnasium.make("formation_mj/Tracking-v0", …)``: one robot tracks a reference
  (`formation_mj.envs.tracking_v0.TrackingEnv`); ``gymnasium.make_vec(…, num_envs=B,
  vectorization_mode="vector_entry_point")``: B copies stepped together
  (`formation_mj.envs.tracking_v0.TrackingVectorEnv`).
- `formation_mj.envs.transport_v0`: N robots carry a box (PettingZoo ``parallel_env``,
  ``env``, ``raw_env``; ``pettingzoo.make("parallel", "formation_mj/Transport-v0")``).
- `formation_mj.envs.follow_v0`: N followers keep a chain behind a leader robot (PettingZoo;
  ``pettingzoo.make("parallel", "formation_mj/Follow-v0")``).

Importing this package (or ``formation_mj``) registers the ids; it imports no simulator
until an env is made.
"""

from __future__ import annotations

TRACKING_ID = "formation_mj/Tracking-v0"
TRACKING_MAX_EPISODE_STEPS = 400  # the TimeLimit the Tracking-v0 id is registered with
TRANSPORT_ID = "formation_mj/Transport-v0"
FOLLOW_ID = "formation_mj/Follow-v0"


def register_envs() -> None:
    """Register the Gymnasium id and, where the installed PettingZoo has a registry, the
    PettingZoo ids. Safe to call more than once."""
    import gymnasium

    if TRACKING_ID not in gymnasium.registry:
        gymnasium.register(id=TRACKING_ID, entry_point="formation_mj.envs.tracking_v0:env",
                           vector_entry_point="formation_mj.envs.tracking_v0:TrackingVectorEnv",
                           max_episode_steps=TRACKING_MAX_EPISODE_STEPS)
    try:
        from pettingzoo.env_registry.registration import _get_registry, register
    except ImportError:  # PettingZoo releases before 1.27 have no registry
        return
    for kind, entry in (("parallel", "parallel_env"), ("aec", "env")):
        if TRANSPORT_ID not in _get_registry(kind):
            register(kind, TRANSPORT_ID, entry_point=f"formation_mj.envs.transport_v0:{entry}")
        if FOLLOW_ID not in _get_registry(kind):
            register(kind, FOLLOW_ID, entry_point=f"formation_mj.envs.follow_v0:{entry}")


register_envs()
