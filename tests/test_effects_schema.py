"""One effects schema (`formation_mj.control.effects`) for scenario runs and envs: the same
fields are accepted by both, each runner refuses what it does not model, the old names are
answered with the new ones, and the effects new to a runner act."""

from __future__ import annotations

import tomllib
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import formation_mj.envs  # noqa: F401  (registers the ids)
from formation_mj.control.effects import EFFECT_FIELDS, Effects
from formation_mj.envs import TRACKING_ID, follow_task, follow_v0, transport_task, transport_v0
from formation_mj.errors import ConfigError
from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent
ENV_TABLE = {"sensor_noise": 0.01, "sensor_dropout": 0.2, "command_delay": 0.2, "command_loss": 0.1}
FOLLOW_TABLE = {**ENV_TABLE, "message_delay": 0.3, "message_loss": 0.25}


def pentagon(effects=None, duration=40.0):
    data = tomllib.loads((ROOT / "envs" / "s000_ex2_pentagon.toml").read_text())
    data["duration"] = duration
    if effects is not None:
        data["effects"] = effects
    return scenario_from_dict(data, "s000_ex2_pentagon.toml")


# --- one schema ------------------------------------------------------------------------------
@pytest.mark.parametrize("make, table", [
    (lambda **kw: transport_v0.parallel_env(backend="kinematic", **kw), ENV_TABLE),
    (lambda **kw: follow_v0.parallel_env(backend="kinematic", **kw), FOLLOW_TABLE),
    (lambda **kw: gymnasium.make(TRACKING_ID, backend="kinematic", **kw).unwrapped, ENV_TABLE),
])
def test_a_scenario_effects_table_is_an_env_keyword(make, table):
    """The table a scenario's [effects] holds is the env's effects= keyword, read alike."""
    env = make(effects=table)
    env.reset(seed=0)
    assert env.episode.effects == pentagon(table).effects == Effects(**table)
    steps = env.episode.command_delay_steps, env.episode.message_delay_steps
    assert steps == (2, 3 if "message_delay" in table else 0)  # control_dt 0.1 s


def test_every_field_is_in_the_table_and_the_defaults_are_ideal():
    assert list(EFFECT_FIELDS) == [f for f in Effects.__dataclass_fields__]
    assert Effects().ideal and Effects().active() == []
    assert Effects(command_loss=0.1).active() == ["command_loss"]


@pytest.mark.parametrize("env_name, make, field", [
    ("transport_v0", lambda kw: transport_v0.parallel_env(backend="kinematic", **kw), "message_delay"),
    ("transport_v0", lambda kw: transport_v0.parallel_env(backend="kinematic", **kw), "odometry"),
    ("follow_v0", lambda kw: follow_v0.parallel_env(backend="kinematic", **kw), "controller_rate"),
    ("Tracking-v0", lambda kw: gymnasium.make(TRACKING_ID, backend="kinematic", **kw), "message_loss"),
])
def test_an_env_refuses_an_effect_it_does_not_model(env_name, make, field):
    value = {"odometry": {"ticks_per_rev": 1024}, "controller_rate": 5.0}.get(field, 0.1)
    with pytest.raises(ConfigError) as info:
        make({"effects": {field: value}})
    assert info.value.field == f"{env_name}.effects.{field}"
    assert "does not model" in info.value.message and "command_delay" in info.value.message
    if EFFECT_FIELDS[field].randomizable:
        with pytest.raises(ConfigError) as info:
            make({"randomize": {field: (0.0, 0.1)}})
        assert info.value.field == f"{env_name}.randomize.{field}"


def test_what_each_env_models():
    assert transport_task.EFFECTS == ("sensor_noise", "sensor_dropout", "command_delay", "command_loss")
    assert follow_task.EFFECTS == transport_task.EFFECTS + ("message_delay", "message_loss")


@pytest.mark.parametrize("kwargs, field, new", [
    ({"conditions": {"action_delay": 1}}, "transport_v0.conditions.action_delay", "command_delay"),
    ({"conditions": {"packet_loss": 0.1}}, "transport_v0.conditions.packet_loss", "command_loss"),
    ({"conditions": {"sensor_noise": 0.1}}, "transport_v0.conditions.sensor_noise", "effects="),
    ({"randomize": {"action_delay": (0, 3)}}, "transport_v0.randomize.action_delay", "seconds"),
    ({"effects": {"packet_loss": 0.1}}, "transport_v0.effects.packet_loss", "command_loss"),
    ({"effects": {"command_delay": 0.15}}, "transport_v0.effects.command_delay", "whole multiple"),
    ({"randomize": {"command_delay": (0.0, 0.25)}}, "transport_v0.randomize.command_delay", "whole multiple"),
    ({"effects": {"command_loss": 1.5}}, "transport_v0.effects.command_loss", "[0, 1]"),
])
def test_bad_or_renamed_env_effects_name_the_field(kwargs, field, new):
    with pytest.raises(ConfigError) as info:
        transport_v0.parallel_env(backend="kinematic", **kwargs)
    assert info.value.field == field and new in info.value.message


def test_old_scenario_names_are_answered_with_the_new_ones():
    with pytest.raises(ConfigError) as info:
        pentagon({"channel": {"delay": 0.1}})
    assert info.value.field == "effects.channel" and "message_delay" in info.value.message
    with pytest.raises(ConfigError) as info:
        pentagon({"encoders": {"ticks_per_rev": 1024}})
    assert info.value.field == "effects.encoders" and "odometry" in info.value.message


def test_a_randomized_delay_is_whole_control_steps_drawn_from_the_seed():
    env = transport_v0.parallel_env(backend="kinematic", randomize={"command_delay": (0.0, 0.3)})
    drawn = []
    for seed in range(40):
        env.reset(seed=seed)
        drawn.append(env.episode.command_delay_steps)
        assert env.episode.effects.command_delay == pytest.approx(0.1 * drawn[-1])
    assert set(drawn) == {0, 1, 2, 3}


# --- the effects new to a runner act --------------------------------------------------------
def _observations(env, steps, seed=0):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):  # every robot drives ahead: the observations change every step
        obs, *_ = env.step({a: np.array([0.3, 0.05], np.float32) for a in env.agents})
        out.append(obs)
    return out


def test_sensor_dropout_keeps_an_agents_last_observation():
    """At dropout 1 an agent never sees past its first observation; at 0.5 about half of its
    new observations do not come (each agent its own draw); at 0 every one does."""
    frozen = _observations(transport_v0.parallel_env(backend="kinematic",
                                                     effects={"sensor_dropout": 1.0}), 20)
    assert all(np.array_equal(o[a], frozen[0][a]) for o in frozen for a in frozen[0])
    half = _observations(transport_v0.parallel_env(backend="kinematic",
                                                   effects={"sensor_dropout": 0.5}), 60)
    kept = np.array([[np.array_equal(half[k][a], half[k - 1][a]) for a in half[0]] for k in range(1, 61)])
    assert 0.35 < kept.mean() < 0.65
    assert kept.mean(axis=1).std() > 0.05  # the agents are not held together
    moving = _observations(transport_v0.parallel_env(backend="kinematic"), 20)
    assert not any(np.array_equal(moving[k]["robot_0"], moving[k - 1]["robot_0"]) for k in range(1, 21))


def test_follow_messages_have_their_own_delay():
    """The predecessor's (v, ω) reach a follower through message_delay, not command_delay:
    with the messages 0.3 s late the received velocities lag the sent ones by three steps."""
    env = follow_v0.parallel_env(backend="kinematic", effects={"message_delay": 0.3})
    env.reset(seed=0)
    task, copies = env.task, env.copies
    sent, received = [], []
    for _ in range(12):
        env.step({a: np.array([0.5, 0.2], np.float32) for a in env.agents})
        sent.append(task.velocities[0, task.follows].copy())
        received.append(task.received[0].copy())
    assert copies.channel.ideal[0]  # the commands went straight through
    np.testing.assert_array_equal(received[5:], sent[2:-3])
    assert not np.array_equal(received[5:], sent[5:])


def test_scenario_commands_are_delayed_and_lost():
    """command_delay 0.5 s: the robots stand still for 0.5 s, then drive; command_loss 1: they
    never receive a command. The recorded cmd is the controller's in both."""
    delayed = run(pentagon({"command_delay": 0.5}, duration=2.0), progress=False, verbose=False).records
    speed = np.abs(delayed["vel"][:, :, 0])
    t = delayed["t"]
    assert speed[t < 0.49].max() == 0.0 and speed[(t > 0.55) & (t < 0.65)].max() > 0.5
    assert np.abs(delayed["cmd"][0]).max() > 0.1
    lost = run(pentagon({"command_loss": 1.0}, duration=2.0), progress=False, verbose=False).records
    assert np.array_equal(lost["pose"][-1], lost["pose"][0])


def test_scenario_sensor_effects_reach_the_controller():
    """Measured on the 40 s pentagon (RMS place error over the run): truth 1.039 m, noise
    0.05 1.052 m, dropout 0.9 1.337 m. Noise changes the commands but the law holds; a
    controller that sees nine readings in ten go missing falls behind."""
    truth = run(pentagon(), progress=False, verbose=False)
    noisy = run(pentagon({"sensor_noise": 0.05}), progress=False, verbose=False)
    dropped = run(pentagon({"sensor_dropout": 0.9}), progress=False, verbose=False)
    assert not np.array_equal(noisy.records["cmd"], truth.records["cmd"])
    assert noisy.metrics["rms_error"] == pytest.approx(truth.metrics["rms_error"], rel=0.05)
    assert dropped.metrics["rms_error"] > 1.2 * truth.metrics["rms_error"]
    again = run(pentagon({"sensor_noise": 0.05}), progress=False, verbose=False)
    assert np.array_equal(again.records["cmd"], noisy.records["cmd"])  # drawn from the seed
