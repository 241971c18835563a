"""``transport_v0.vector_env(backend="warp")`` on Warp's CPU device against the CPU MuJoCo
vector env (``backend="mujoco"``), and the Warp batch's per-copy parameters, resets and
refusals. Skipped where ``mujoco_warp`` is missing (``make test`` installs the ``warp`` extra).

The tolerance. B = 4 copies, seed 7, 20 control steps (2 s) of uniform random actions in
[-1, 1] (generator seed 11). Measured (2026-12-25, mujoco 4.2.0, mujoco-warp 4.2.0,
warp-lang 1.20.1, Warp's CPU device), Warp minus CPU MuJoCo over all steps, copies and robots:

- robot position: max 1.6e-2 m, median 2.8e-3 m; heading: max 0.23 rad, median 0.024 rad;
  box position: max 1.1e-2 m;
- observations: max 2.2 (a yaw-rate entry, range ±10), median 4e-3; rewards: max 0.065,
  median 0.014; the first observations (after reset, before any physics) 2.2e-7.

That is not Warp's error: the CPU env is itself that sensitive here. Rounding the CPU copies'
start qpos to float32 (1e-8 m) moves CPU MuJoCo by 3e-3 m and 0.03 rad after ONE control step
and by 2.0e-2 m and 0.27 rad after 20 — the same size as Warp's difference (the box lands on
five plates at reset and is pushed around by random commands: which contacts stick or slip is
decided by differences at the float32 level). Tightening CPU MuJoCo's solver (tolerance
1e-12, 200 iterations) moves it by 1e-6 m for 13 steps and then by 6e-3 m. So the test
asserts bounds about 3x above the measured figures, and that Warp's largest difference is
within 3x of CPU MuJoCo's own float32 spread, measured in the same test.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

import warp as wp  # noqa: E402

from formation_mj.envs import follow_v0, transport_v0  # noqa: E402
from formation_mj.errors import ConfigError  # noqa: E402
from formation_mj.physics.batched_warp import PER_WORLD_FIELDS, WarpMujocoBatch  # noqa: E402

wp.config.quiet = True
B, HORIZON, SEED, ACTION_SEED = 4, 20, 7, 11
# (max, median) bounds, about 3x the measured figures of the module docstring
POSITION = (0.05, 0.01)  # [m]
HEADING = (0.7, 0.08)  # [rad]
BOX = 0.04  # [m] max
OBSERVATION = (6.0, 0.015)
REWARD = (0.2, 0.05)


def rollout(backend: str, float32_start: bool = False, **kwargs) -> dict[str, np.ndarray]:
    """Poses, box positions, observations and rewards of B copies over HORIZON steps."""
    env = transport_v0.vector_env(num_envs=B, backend=backend, **kwargs)
    obs, _ = env.reset(seed=SEED)
    if float32_start:  # CPU MuJoCo from its own start rounded to float32 (its own sensitivity)
        for sim in env.batch.sims:
            sim.data.qpos[:] = sim.data.qpos.astype(np.float32)
    rng = np.random.default_rng(ACTION_SEED)
    out: dict[str, list] = {"poses": [], "box": [], "obs": [obs], "rewards": []}
    for _ in range(HORIZON):
        obs, rewards, terminated, _, infos = env.step(rng.uniform(-1.0, 1.0, (B, 5, 2)))
        assert not terminated.any(), infos["diverged"]
        out["poses"].append(env.batch.robot_poses())
        out["box"].append(env.batch.payload_poses()[:, :3])
        out["obs"].append(obs)
        out["rewards"].append(rewards[:, 0])
    env.close()
    return {name: np.array(values) for name, values in out.items()}


def differences(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    turn = a["poses"][..., 2] - b["poses"][..., 2]
    return {"position": np.linalg.norm(a["poses"][..., :2] - b["poses"][..., :2], axis=-1),
            "heading": np.abs(np.arctan2(np.sin(turn), np.cos(turn))),
            "box": np.linalg.norm(a["box"] - b["box"], axis=-1),
            "obs": np.abs(a["obs"] - b["obs"]), "rewards": np.abs(a["rewards"] - b["rewards"])}


@pytest.mark.slow
def test_warp_vector_env_matches_the_cpu_vector_env():
    cpu = rollout("mujoco")
    warp = rollout("warp", device="cpu")
    spread = differences(rollout("mujoco", float32_start=True), cpu)
    diff = differences(warp, cpu)
    moved = np.linalg.norm(cpu["poses"][-1, ..., :2] - cpu["poses"][0, ..., :2], axis=-1)
    assert np.median(moved) > 5 * POSITION[1]  # the robots travel (2-12 cm): not a standstill
    assert diff["obs"][0].max() < 1e-6  # the start, before any physics: float32 rounding only
    for name, (high, middle) in (("position", POSITION), ("heading", HEADING), ("obs", OBSERVATION),
                                 ("rewards", REWARD)):
        assert diff[name].max() < high and np.median(diff[name]) < middle, (
            f"{name}: Warp - CPU max {diff[name].max():.2e}, median {np.median(diff[name]):.2e}")
    assert diff["box"].max() < BOX
    assert diff["position"].max() < 3 * spread["position"].max()  # within CPU MuJoCo's own float32 spread


def warp_batch(n: int) -> WarpMujocoBatch:
    env = transport_v0.vector_env(num_envs=1)  # (only its task: the template world)
    return WarpMujocoBatch(env.task.build_simulator(), n, device="cpu")


def test_every_field_the_conditions_change_is_per_world():
    """`MujocoSimulator.apply_conditions` (with its mj_setConst) changes no field of Warp's
    model that the physics reads and `PER_WORLD_FIELDS` leaves shared between the copies."""
    import mujoco_warp as mjw

    batch = warp_batch(2)
    model = batch.template.model
    warp_fields = {name for name in dir(mjw.Model) if not name.startswith("_")} | set(vars(batch.m))
    before = {name: np.array(getattr(model, name)) for name in warp_fields
              if isinstance(getattr(model, name, None), np.ndarray)}
    conditions = batch.conditions(0).replace(floor_friction=0.4, castor_friction=0.1, wheel_stiction=0.01,
                                             payload_mass=6.0, payload_friction=0.5, voltage_scale=0.8,
                                             torque_scale=0.9)
    batch.apply_conditions(1, conditions)
    changed = {name for name, value in before.items() if not np.array_equal(value, getattr(model, name))}
    render_only = {"light_poscom0"}  # (mj_setConst moves the lights with the com: rendering only)
    assert changed and changed - render_only <= set(PER_WORLD_FIELDS)
    assert not np.array_equal(batch._fields["geom_friction"][0], batch._fields["geom_friction"][1])
    assert batch.conditions(1) == conditions


@pytest.mark.slow
def test_per_world_friction_changes_the_trajectory_and_a_reset_leaves_the_others():
    batch = warp_batch(3)
    slippery = batch.conditions(0).replace(floor_friction=0.05)
    batch.apply_conditions(1, slippery)
    poses = np.repeat(batch.template.robot_poses()[None], 3, axis=0)
    batch.reset(range(3), poses)
    commands = np.tile([0.2, 2.0], (3, batch.n_robots, 1))
    for _ in range(3):
        assert batch.step(commands) == [None] * 3
    moved = batch.robot_poses()
    assert np.abs(moved[0] - moved[2]).max() < 1e-6  # the same conditions, the same float32 physics
    assert np.abs(moved[1] - moved[0]).max() > 1e-3  # the slippery floor: another trajectory
    # a copy that is not active does not move
    held = batch.robot_poses()
    batch.step(commands, active=np.array([True, False, True]))
    assert np.array_equal(batch.robot_poses()[1], held[1])
    assert np.abs(batch.robot_poses()[0] - held[0]).max() > 1e-4
    # a reset of copy 2 leaves copies 0 and 1 as they are, on the host and on the device
    before = batch.robot_poses()
    batch.reset([2], poses[:1])
    after = batch.robot_poses()
    assert np.array_equal(after[:2], before[:2]) and np.abs(after[2] - poses[0]).max() < 1e-6
    assert batch.times()[2] == 0.0 and batch.times()[0] > 0.0
    batch._unpack(batch._download())  # the device's state, read afresh
    assert np.array_equal(batch.robot_poses(), after)


@pytest.mark.parametrize(("make", "kwargs", "field"), [
    (transport_v0.vector_env, {"backend": "warp", "device": "tpu:3"}, "transport_v0.device"),
    (transport_v0.vector_env, {"backend": "warp", "device": 7}, "transport_v0.device"),
    (transport_v0.vector_env, {"device": "cpu"}, "transport_v0.device"),
    (transport_v0.vector_env, {"backend": "jax"}, "transport_v0.backend"),
    (transport_v0.vector_env, {"backend": "warp", "device": "cpu",
                               "conditions": {"speed_loop": "discrete"}}, "transport_v0.conditions"),
    (follow_v0.vector_env, {"backend": "warp"}, "follow_v0.backend"),
])
def test_bad_backend_or_device_is_refused_naming_the_field(make, kwargs, field):
    with pytest.raises(ConfigError) as err:
        make(num_envs=2, **kwargs)
    assert err.value.field == field
