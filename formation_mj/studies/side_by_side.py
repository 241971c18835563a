"""Two policies side by side in one video: same task, same floor, same seed.

``side_by_side_video(left, right, out_path)`` builds two `formation_mj.envs.transport_v0`
parallel envs with the same ``preset`` and resets both with the same ``seed`` (the same start
poses and conditions), lets each policy act in its own env, and films both every frame with
the overview camera of `formation_mj.physics.render` (fixed on the world, steeply from above,
the box semi-transparent so that all five robots show), the reference path drawn as a blue
line and every robot's target place as a red disc at the height of the box's top (so that a
robot on its place sits right under its disc). Each 640x480 half carries its label, the time,
the mean place error and, once it happened, how its episode ended ("box dropped at t = …",
"collision at t = …", ...); a side whose episode ended stays frozen on its last state.

Frame timing: the envs step at their ``control_dt`` (0.1 s, what the shipped policies were
trained at: a policy acting at another step would see other velocities and hold its actions
for another time, and the physics steps inside ``env.step`` are not exposed), so a state
exists every 0.1 s. Frame j of the video (time j/fps) shows the last state at or before
j/fps: at 30 frames/s each state is shown three times. Nothing is interpolated, and the
motion between states (at most a couple of pixels: the leader moves 6 mm per step) does not
show as judder. Each state is rendered once, however many frames repeat it.

Policies are named as on the command line: a registered controller
(``s000_saturated_tracking``), a shipped policy by name (of a family, its first seed:
`formation_mj.resources.shipped_policy_members`), or the path of an SB3
``model.zip`` or of a training run folder (`formation_mj.rl.training.load_policy`). Bad input
raises `ConfigError` before anything is written; ``main`` prints it as one line and exits 2.

    python -m formation_mj.studies.side_by_side --left s000_saturated_tracking \\
        --right ppo_transport_nominal --out runs/demo_compare/video.mp4 --seconds 30
"""

from __future__ import annotations

import argparse
import math
import sys
import time as _time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from formation_mj import resources
from formation_mj.control.controllers import CONTROLLERS
from formation_mj.errors import ConfigError
from formation_mj.media.overlay import LEGEND, conditions_caption, draw_text
from formation_mj.media.video import Mp4Writer
from formation_mj.physics.render import FrameRenderer, Markers, Polyline, overview_view
from formation_mj.rl.policies import Policy, from_sb3, make

__all__ = ["HALF_SIZE", "PolicySpec", "main", "resolve_policy", "side_by_side_video"]

HALF_SIZE = (640, 480)  # each side's picture (width, height): 1280x480 in all
PAYLOAD_ALPHA = 0.3  # the box as the overview draws it: robots under it stay visible
ELEVATION = -75.0  # [deg] the overview looks down steeply: the 0.6 m box hides no robot
FRAME_MARGIN = 0.6  # [m] around the reference path kept in the picture (box and robots)
SEAM = (235, 235, 235)  # the 2-pixel line between the halves
END_NAMES = {"payload_dropped": "box dropped", "collision": "collision", "flipped": "robot flipped",
             "diverged": "physics diverged"}
OK_COLOR, END_COLOR = (255, 255, 255), (255, 110, 90)


@dataclass
class PolicySpec:
    """A policy named on the command line, resolved: a controller name, a loaded SB3 model
    (``model``) or a ``factory`` env -> Policy (what `formation_mj.studies.compare` hands over),
    with the label shown on its half and the env keywords its side runs under beyond the
    video's (``env_kwargs``)."""

    name: str
    label: str
    controller: str | None = None
    model: Any = None
    factory: Callable[[Any], Policy] | None = None
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def bind(self, env) -> Policy:
        """The policy acting in ``env``."""
        if self.factory is not None:
            return self.factory(env)
        if self.controller is not None:
            return make(self.controller, env)
        want = env.observation_space(env.possible_agents[0]).shape
        got = getattr(getattr(self.model, "observation_space", None), "shape", None)
        if got is not None and tuple(got) != tuple(want):
            raise ConfigError("policy", f"{self.name}: the model observes shape {tuple(got)}, "
                                        f"transport_v0 gives {tuple(want)}")
        return from_sb3(self.model, env, deterministic=True)

    def check_applies(self, env_kwargs: Mapping[str, Any] | None = None) -> None:
        """Bind to a transport_v0 env (the video's task) and drop it: a policy that cannot
        act there is bad input (`ConfigError`) before anything runs."""
        from formation_mj.envs import transport_v0

        env = transport_v0.parallel_env(**{**dict(env_kwargs or {}), **dict(self.env_kwargs)})
        try:
            self.bind(env)
        except ConfigError as err:
            raise ConfigError("policy", f"{self.name}: does not act in transport_v0 "
                                        f"({err.message})") from None
        finally:
            env.close()


def _shipped_model(name: str) -> tuple[Path, str] | None:
    """A shipped policy's model file and what the frame calls it: of a family, its first
    seed (``ppo_transport_nominal seed 0``)."""
    members = resources.shipped_policy_members(name)
    if not members:
        return None
    folder = members[0].parent
    return members[0], (f"{name} {folder.name.replace('_', ' ')}" if folder.name.startswith("seed_")
                        else name)


def resolve_policy(name: str, label: str | None = None) -> PolicySpec:
    """A controller name, a shipped policy name, or a model file / run folder -> `PolicySpec`
    (an SB3 model is loaded here, once). `ConfigError` if it is none of them or the model
    cannot be read."""
    name = str(name)
    if name in CONTROLLERS:
        return PolicySpec(name, label or name, controller=name)
    shipped = _shipped_model(name)
    if shipped is not None:
        path, shown = shipped
    else:
        given = Path(name)
        if not (given.exists() or given.with_suffix(".zip").exists()):
            raise ConfigError("policy", f"{name!r} is neither a controller ({', '.join(CONTROLLERS)}), "
                                        f"a shipped policy nor a model file or run folder")
        path = given
        folder = given if given.is_dir() else given.parent
        shown = folder.name if given.is_dir() or given.name == "model.zip" else given.stem
    from formation_mj.rl.training import load_policy

    try:
        model = load_policy(path)
    except ConfigError:
        raise
    except Exception as err:  # noqa: BLE001 — an unreadable file is bad input
        raise ConfigError("policy", f"{path}: cannot load the model ({type(err).__name__}: {err})") from err
    return PolicySpec(name, label or shown, model=model)


@dataclass
class _Side:
    """One half: its env, policy, renderer, and what it shows."""

    spec: PolicySpec
    env: Any
    policy: Policy
    renderer: FrameRenderer | None = None
    observations: Any = None
    infos: Any = None
    t: float = 0.0
    error: float = 0.0
    end: str | None = None  # the text of how the episode ended, once it did
    done: bool = False
    steps: int = 0
    picture: np.ndarray | None = None  # the render of the current state (no text)

    def start(self, seed: int) -> None:
        self.observations, self.infos = self.env.reset(seed=seed)
        self.policy.reset(self.observations, self.infos)
        now = self.env.now
        self.t = float(now.t[0])
        self.error = float(np.linalg.norm(now.places[0] - now.poses[0, :, :2], axis=1).mean())

    def step(self) -> None:
        actions = self.policy.act(self.observations, self.infos)
        self.observations, _, terms, truncs, self.infos = self.env.step(actions)
        self.steps += 1
        info = self.infos[self.env.possible_agents[0]]
        self.t = float(info["t"])
        self.error = float(np.mean([self.infos[a]["place_error"] for a in self.env.possible_agents]))
        self.picture = None
        if any(terms.values()):
            what = next((END_NAMES[k] for k in ("diverged", "payload_dropped", "collision", "flipped")
                         if info.get(k)), "episode ended")
            self.end = f"{what} at t = {self.t:.1f} s"
            self.done = True
        elif any(truncs.values()):
            self.done = True

    def conditions(self) -> str:
        """The episode's floor friction and battery, e.g. "μ = 0.05, battery 100 %"."""
        return conditions_caption(self.env.episode.physics)

    def lines(self) -> tuple[list[str], list[tuple]]:
        lines = [self.spec.label, self.conditions(), f"t = {self.t:.1f} s",
                 f"mean place error {self.error:.3f} m"]
        colors = [OK_COLOR] * 4
        if self.end is not None:
            lines.append(self.end)
            colors.append(END_COLOR)
        return lines, colors


def _overview(env, seconds: float):
    """The camera, the reference path over the video and the height of the place markers."""
    ts = np.linspace(0.0, seconds, max(2, int(math.ceil(seconds * 4)) + 1))
    path = np.asarray(env.reference.position(ts), dtype=float).reshape(len(ts), 2)
    ring = [(FRAME_MARGIN * math.cos(a), FRAME_MARGIN * math.sin(a), z)
            for a in np.linspace(0.0, 2 * math.pi, 12, endpoint=False) for z in (0.0, 0.3)]
    points = (np.column_stack([path, np.zeros(len(path))])[:, None, :] + np.array(ring)[None]).reshape(-1, 3)
    heading = np.asarray(env.reference.velocity(np.zeros(1)), dtype=float).reshape(-1)[:2]
    fovy = float(env.sim.model.vis.global_.fovy) if hasattr(env.sim, "model") else 45.0
    # overview_view takes the heading as a sequence of floats: the same two numbers as a list
    view = overview_view(points, *HALF_SIZE, fovy, elevation=ELEVATION, heading=heading.tolist())
    if env.sim.payload_pose() is not None:
        marker_z = float(env.now.box[0, 2]) + float(env.params["payload_size"][2]) / 2 + 0.01
    else:
        marker_z = 0.2
    return view, path, marker_z


def side_by_side_video(left_policy: str | PolicySpec, right_policy: str | PolicySpec, out_path: str | Path,
                       seconds: float = 30.0, preset: str = "slippery", seed: int = 0,
                       labels: Sequence[str | None] = (None, None), fps: int = 30, *, progress: bool = True,
                       stills: Sequence[float] = (), stills_dir: str | Path | None = None,
                       env_kwargs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Render ``left_policy`` and ``right_policy`` (names, see the module docstring, or
    resolved `PolicySpec`) side by side on transport_v0 with ``preset`` (or the keywords
    ``env_kwargs``, e.g. a comparison cell's), both reset with ``seed``, for ``seconds`` of
    simulated time at ``fps`` frames a second, into ``out_path`` (mp4, written atomically:
    it appears only when finished). ``labels`` overrides the names shown on each half.
    ``stills``: times [s] whose frames are also saved as PNG in ``stills_dir``.

    Returns a summary: frames, size, wall time, frames/s, and per side the label, steps
    taken, how the episode ended (None: it ran to the end) and the last mean place error.
    `ConfigError` for bad input, before anything is written."""
    from formation_mj.envs import transport_v0

    if not isinstance(seconds, (int, float)) or not math.isfinite(seconds) or seconds <= 0:
        raise ConfigError("seconds", f"expected a positive number of seconds, got {seconds!r}")
    if isinstance(fps, bool) or not isinstance(fps, int) or not 1 <= fps <= 120:
        raise ConfigError("fps", f"expected an integer in [1, 120], got {fps!r}")
    out_path = Path(out_path)
    if out_path.suffix.lower() != ".mp4":
        raise ConfigError("out", f"{out_path}: the video must be an .mp4 file")
    if out_path.is_dir():
        raise ConfigError("out", f"{out_path} is a folder")
    labels = list(labels) + [None] * (2 - len(labels))
    specs = [p if isinstance(p, PolicySpec) else resolve_policy(p, label)
             for p, label in zip((left_policy, right_policy), labels)]
    base: dict[str, Any] = {"preset": preset} if env_kwargs is None else dict(env_kwargs)
    dt = float(base.setdefault("control_dt", 0.1))
    base["max_cycles"] = max(1, int(math.ceil(seconds / dt - 1e-9)))
    sides = []
    for spec in specs:
        env = transport_v0.parallel_env(**{**base, **dict(spec.env_kwargs)})
        sides.append(_Side(spec, env, spec.bind(env)))
    for side in sides:
        side.start(seed)
    n_frames = int(math.floor(seconds * fps + 1e-6)) + 1
    view, path, marker_z = _overview(sides[0].env, seconds)
    still_frames = {min(n_frames - 1, int(round(t * fps))): t for t in stills}
    if still_frames and stills_dir is None:
        raise ConfigError("stills_dir", "give a folder for the stills")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    width, height = HALF_SIZE
    started = _time.perf_counter()
    try:
        for side in sides:
            side.renderer = FrameRenderer(side.env.sim, width, height, view=view, payload_alpha=PAYLOAD_ALPHA)
        from tqdm import tqdm

        desc = f"side by side: {specs[0].label} | {specs[1].label}"
        with Mp4Writer(out_path, (2 * width, height), fps) as video, \
                tqdm(total=n_frames, desc=desc, unit="frame", mininterval=0.5,
                     disable=not (progress and sys.stderr.isatty())) as bar:  # a bar on a terminal only
            for j in range(n_frames):
                due = int(math.floor(j / fps / dt + 1e-6))  # the last control step at or before j/fps
                halves = []
                for side in sides:
                    while not side.done and side.steps < due:
                        side.step()
                    if side.picture is None:
                        assert side.renderer is not None  # every side got one before the loop
                        side.picture = side.renderer.render([
                            Polyline(path),
                            Markers(np.column_stack([side.env.now.places[0],
                                                     np.full(len(side.env.possible_agents), marker_z)]))])
                    half = side.picture.copy()
                    lines, colors = side.lines()
                    draw_text(half, lines, colors=colors)
                    draw_text(half, [LEGEND], (10, height - 30), size=14, bold_first=False)  # on both
                    halves.append(half)
                frame = np.concatenate(halves, axis=1)
                frame[:, width - 1:width + 1] = SEAM
                video.write(frame)
                if j in still_frames:
                    import imageio.v3 as iio

                    assert stills_dir is not None  # refused above when there are stills to save
                    Path(stills_dir).mkdir(parents=True, exist_ok=True)
                    iio.imwrite(Path(stills_dir) / f"frame_t{j / fps:06.2f}.png", frame)
                bar.update(1)
            frames = video.frames
    finally:
        for side in sides:
            if side.renderer is not None:
                side.renderer.close()
            side.env.close()
    wall = _time.perf_counter() - started
    return {"out": str(out_path), "frames": frames, "size": [2 * width, height], "fps": fps,
            "seconds": seconds, "preset": base.get("preset", "nominal"), "seed": seed, "wall_s": wall,
            "frames_per_s": frames / wall if wall > 0 else None,
            "sides": [{"policy": s.spec.name, "label": s.spec.label, "steps": s.steps, "end": s.end,
                       "t_end": s.t, "mean_place_error": s.error} for s in sides]}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints the usage too)
        print(f"{self.prog}: {message}", file=sys.stderr)
        raise SystemExit(2)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m formation_mj.studies.side_by_side --left A --right B --out video.mp4``; bad input:
    one line on stderr, exit 2, nothing written."""
    parser = _Parser(prog="side_by_side", description=__doc__.splitlines()[0])
    parser.add_argument("--left", default="s000_saturated_tracking",
                        help="controller, shipped policy or model")
    parser.add_argument("--right", required=True, help="controller, shipped policy or model")
    parser.add_argument("--out", default="runs/demo_compare/video.mp4", help="the mp4 to write")
    parser.add_argument("--seconds", type=float, default=30.0, help="simulated time [s]")
    parser.add_argument("--preset", default="slippery", help="transport_v0 condition preset")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fps", type=int, default=30)
    parser.add_argument("--left-label", default=None)
    parser.add_argument("--right-label", default=None)
    parser.add_argument("--stills", default=None, metavar="DIR",
                        help="also save the frames at t = 0, the middle and the end as PNG here")
    parser.add_argument("--no-progress", action="store_true")
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help (0) or a refusal (2, already printed)
        return int(stop.code or 0)
    stills = (0.0, args.seconds / 2, args.seconds) if args.stills else ()
    try:
        summary = side_by_side_video(args.left, args.right, args.out, args.seconds, args.preset, args.seed,
                                     (args.left_label, args.right_label), args.fps,
                                     progress=not args.no_progress, stills=stills, stills_dir=args.stills)
    except ConfigError as err:
        print(f"side_by_side: {err}", file=sys.stderr)
        return 2
    for side in summary["sides"]:
        print(f"{side['label']}: {side['end'] or 'carried to the end'}, mean place error "
              f"{side['mean_place_error']:.3f} m at t = {side['t_end']:.1f} s")
    print(f"wrote {summary['out']} ({summary['frames']} frames, {summary['frames_per_s']:.1f} frames/s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
