"""The side-by-side comparison video, with real envs, real rendering and real ffmpeg: its
frame count and size, that different policies give different halves and the same policy on
the same seed the same scene, that the overlay is drawn, and that bad input is refused before
anything is written. (The single-controller video is tests/test_render.py's.)"""

from __future__ import annotations

import gymnasium
import imageio.v3 as iio
import numpy as np
import pytest

from formation_mj.studies.side_by_side import HALF_SIZE, main, side_by_side_video

W, H = HALF_SIZE
TEXT = (slice(10, 80), slice(12, 240))  # rows, columns of the overlay's box (label, t, error)
SCENE = (slice(120, H), slice(2, W - 2))  # of a half, below the overlay, off the seam: only the scene


@pytest.fixture(scope="module")
def untrained_model(tmp_path_factory):
    """An untrained PPO for transport_v0's spaces, saved as a model.zip with the safe format
    beside it (what loads): it acts, and not like the controller (training one is not what
    is tested here)."""
    from stable_baselines3 import PPO

    from formation_mj.envs import transport_v0

    env = transport_v0.parallel_env()

    class Spaces(gymnasium.Env):
        observation_space = env.observation_space("robot_0")
        action_space = env.action_space("robot_0")

    from formation_mj.rl.policy_files import save_safe

    path = tmp_path_factory.mktemp("model") / "model.zip"
    model = PPO("MlpPolicy", Spaces(), n_steps=64, batch_size=64, seed=0, device="cpu")
    model.save(path)
    save_safe(model, path.parent, config={"env_name": "transport", "env_kwargs": {}})  # what is loaded
    return path


@pytest.mark.slow
def test_video_has_every_frame_and_the_halves_differ(tmp_path, untrained_model):
    out = tmp_path / "compare" / "video.mp4"
    summary = side_by_side_video("s000_saturated_tracking", str(untrained_model), out, seconds=2.0,
                                 fps=30, progress=False, labels=("controller", None))
    frames = iio.imread(out)
    # frames at 0, 1/30, ..., 2.0 s: 61, two 640x480 halves
    assert frames.shape == (61, H, 2 * W, 3) == (summary["frames"], *summary["size"][::-1], 3)
    # a model.zip is labelled by its folder
    assert [s["label"] for s in summary["sides"]] == ["controller", untrained_model.parent.name]
    for side in summary["sides"]:  # neither episode ended in 2 s: 20 control steps each
        assert side["steps"] == 20 and side["end"] is None
    first, last = frames[0].astype(int), frames[-1].astype(int)
    left, right = last[:, :W], last[:, W:]
    # the same seed: the same start on both sides (up to the encoder's rounding)
    assert np.abs(first[:, :W][SCENE] - first[:, W:][SCENE]).mean() < 2.0
    # different policies: different scenes after 2 s
    assert np.abs(left[SCENE] - right[SCENE]).mean() > 2.0
    # the scene moved on the controller's side (the camera is fixed on the world)
    assert np.abs(left[SCENE] - first[:, :W][SCENE]).mean() > 1.0
    # the overlay: white text on a dark box on each half
    for half in (left, right):
        box = half[TEXT]
        assert (box.min(axis=2) > 200).mean() > 0.03  # text pixels
        assert np.median(box) < 90  # the dark box behind them
    assert not list(out.parent.glob(".*partial*"))


@pytest.mark.slow
def test_stills_and_the_command_line(tmp_path, capsys):
    """main writes the video and PNG stills at t = 0, the middle and the end; the same
    controller on both sides under one seed shows the same scene on both halves."""
    out = tmp_path / "v.mp4"
    stills = tmp_path / "stills"
    rc = main(["--left", "s000_saturated_tracking", "--right", "s000_saturated_tracking",
               "--out", str(out), "--seconds", "1", "--fps", "10", "--stills", str(stills),
               "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    assert iio.imread(out).shape == (11, H, 2 * W, 3)
    pngs = sorted(stills.glob("*.png"))
    assert [p.name for p in pngs] == ["frame_t000.00.png", "frame_t000.50.png", "frame_t001.00.png"]
    end = iio.imread(pngs[-1]).astype(int)
    assert np.array_equal(end[:, :W][SCENE], end[:, W:][SCENE])  # PNG: lossless, bit for bit
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("args, expect", [
    (["--right", "no_such_policy"], "no_such_policy"),
    (["--right", "s000_saturated_tracking", "--preset", "icy"], "preset"),
    (["--right", "s000_saturated_tracking", "--seconds", "-1"], "seconds"),
    (["--right", "s000_saturated_tracking", "--seconds", "nan"], "seconds"),
    (["--left", "BAD_ZIP", "--right", "s000_saturated_tracking"], "bad.zip"),
    (["--right", "s000_saturated_tracking", "--fps", "x"], "--fps"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, args, expect):
    bad = tmp_path / "models" / "bad.zip"
    bad.parent.mkdir()
    bad.write_bytes(b"not a zip")
    out = tmp_path / "out" / "video.mp4"
    args = [str(bad) if a == "BAD_ZIP" else a for a in args]
    assert main(args + ["--out", str(out), "--no-progress"]) == 2
    ours = [line for line in capsys.readouterr().err.splitlines() if line.startswith("side_by_side")]
    assert len(ours) == 1 and expect in ours[0]
    assert not (tmp_path / "out").exists()


def test_demo_compare_needs_its_shipped_policy(tmp_path, monkeypatch, capsys):
    """``formation-mj demo --compare`` checks its policy before running anything."""
    from formation_mj import cli

    monkeypatch.setitem(cli.DEMO_COMPARE, "right", "no_such_policy")
    assert cli.main(["demo", "--out", str(tmp_path / "demo"), "--compare", "--no-progress"]) == 2
    assert "no_such_policy" in capsys.readouterr().err
    assert not (tmp_path / "demo").exists()


@pytest.mark.parametrize("right, words", [
    ("s001_cascade", "no default gains"),  # a law of another task
    ("ppo_tracking", "the model observes shape (9,), transport_v0 gives (15,)"),  # a policy of another task
])
def test_demo_compare_refuses_a_side_that_cannot_drive_the_transport_before_the_demo(tmp_path, capsys, right,
                                                                                     words):
    """``demo --compare --right NAME``: a name that resolves but cannot act in transport_v0 is
    one line, exit 2, before the 60-s demo run (which used to run first, then fail)."""
    from formation_mj import cli

    code = cli.main(["demo", "--out", str(tmp_path / "demo"), "--compare", "--right", right, "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert f"{right}: does not act in transport_v0" in err and words in err, err
    assert not (tmp_path / "demo").exists()


def test_each_half_says_its_conditions():
    """The overlay names the floor and the battery the episode runs on (issue 18: "μ = 0.05"
    on the side-by-side's frames)."""
    from formation_mj.envs import transport_v0
    from formation_mj.studies.side_by_side import _Side, resolve_policy

    spec = resolve_policy("s000_saturated_tracking")
    env = transport_v0.parallel_env(preset="slippery", conditions={"voltage_scale": 0.5})
    side = _Side(spec, env, spec.bind(env))
    side.start(0)
    lines, colors = side.lines()
    assert lines[:2] == ["s000_saturated_tracking", "μ = 0.05, battery 50 %"] and len(colors) == len(lines)
