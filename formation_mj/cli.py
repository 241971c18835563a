"""The ``formation-mj`` command line. Its options are documented once, in the argparse parsers
below: ``formation-mj COMMAND --help`` prints them and docs/gen/gen_cli.py makes the site's CLI
reference from them; this docstring says what the commands write and their exit status.

``run`` writes trajectory.npz, metrics.json, plots/ (and video.mp4 with --video) to DIR
(default ``runs/<scenario name>/``). DIR must be new or empty, or hold an earlier run that
``--overwrite`` replaces whole; the run is written aside and put in place at the end, so DIR
never mixes two runs' files (`formation_mj.pipeline.output`). ``demo`` runs
``envs/transport_pentagon.toml`` on the MuJoCo backend with video (default ``runs/demo/``).
``run --backend both`` runs the scenario on both backends into DIR/kinematic/ and
DIR/mujoco/ and writes DIR/comparison.json with their metrics side by side (also printed).
``evaluate`` writes its JSON result to ``<run>/evaluation_<preset>_<seed>.json`` (or
``--out FILE``) and prints a short summary table. ``compare`` runs policies over a grid of
conditions into DIR (default ``runs/compare_<task>/``; `formation_mj.studies.compare`), resuming
an interrupted comparison; bad input exits 2 before anything is written.
``list`` prints the robot types, controllers, condition presets and shipped scenarios, one
line each. ``check`` prints the controller's feasibility report without running (exit
status 1 if a condition fails). ``--time-scale S`` (0 < S <= 1) runs or checks the scenario
slowed by S (`formation_mj.pipeline.time_scale`: every speed and rate x S, every duration / S,
the same paths; metrics.json["time_scale"] = S).

Exit status of ``run`` and ``demo``:

- 0: the run completed;
- 1: the physics diverged (what was valid before it is written; metrics.json["diverged"]);
- 2: bad input — a missing, malformed or invalid scenario file, an --out folder that is
  refused or cannot be written, a run too long for the memory — printed as one line
  ``error: <file>: <field>: <message>`` (or ``error: --out: ...``) on stderr, before
  anything is written;
- 130 / 143: interrupted by SIGINT (Ctrl-C) / SIGTERM: the loop stops, what was recorded is
  written (metrics.json["interrupted"] is true) and the video closed.
"""

from __future__ import annotations

import argparse
import errno
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TypedDict

from formation_mj.errors import ConfigError
from formation_mj.resources import shipped_scenarios

DEMO_SCENARIO = "transport_pentagon"  # a shipped scenario, found by name


class DemoCompare(TypedDict):
    """The pair, length, floor and seed of ``demo --compare`` (`DEMO_COMPARE`)."""

    left: str
    right: str
    seconds: float
    preset: str
    seed: int


# demo --compare: the seed 000 controller against the shipped nominal policy (its seed 0), side
# by side on the slippery floor (formation_mj.studies.side_by_side), into DIR/compare.mp4
DEMO_COMPARE = DemoCompare(left="s000_saturated_tracking", right="ppo_transport_nominal",
                           seconds=20.0, preset="slippery", seed=0)
ALLOW_PICKLE_HELP = ("also load SB3 .zip models and VecNormalize .pkl files: they are pickles, and "
                     "loading one runs whatever code it carries (only for files you trust; run folders "
                     "in the safe format, policy.json, need no such flag)")
# module -> the optional extra (pyproject.toml) that installs it
OPTIONAL_MODULES = {"stable_baselines3": "rl", "torch": "rl", "optuna": "rl", "supersuit": "rl",
                    "tensorboard": "rl", "ray": "ray", "mujoco_warp": "warp", "benchmarl": "benchmarl",
                    "torchrl": "benchmarl", "tensordict": "benchmarl"}
# `train --library benchmarl --algorithm ...` (formation_mj.benchmarl.train.ALGORITHMS, named here
# so that the parser does not import BenchMARL)
BENCHMARL_ALGORITHMS = ("mappo", "ippo")
EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 1
EXIT_SIGNAL_BASE = 128  # the shell's convention: 128 + signal number (130 SIGINT, 143 SIGTERM)


class _DefaultsShown(argparse.HelpFormatter):
    """--help shows an option's default where it has one and its help does not say it."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if ("default" in text or default is False or default is argparse.SUPPRESS
                or (isinstance(default, list) and not default) or action.required):
            return text
        if default is None:  # an option that changes nothing unless given
            return text if action.nargs == 0 else f"{text} (default: not set)"
        return f"{text} (default: {default})"


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line (exit status 2) and shows every
    option's default in --help."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _DefaultsShown)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D401
        self.exit(EXIT_BAD_INPUT, f"error: {self.prog}: {message} (see --help)\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="formation-mj",
                     description="MuJoCo testbed for formation control of differential-drive "
                                 "robots.")
    from formation_mj import __version__

    parser.add_argument("--version", action="version", version=f"formation-mj {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser("run", help="run a scenario file and write its outputs")
    run.add_argument("scenario",
                     help="scenario TOML file, or the name of a shipped one (formation-mj list)")
    run.add_argument("--backend", choices=("kinematic", "mujoco", "both"), default=None,
                     help="simulator backend (default: the scenario's); both: side by side")
    run.add_argument("--out", metavar="DIR", default=None,
                     help="output folder (default: runs/<scenario name>/)")
    run.add_argument("--overwrite", action="store_true",
                     help="replace an earlier run in DIR (whole)")
    run.add_argument("--video", action="store_true", help="also write DIR/video.mp4")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--time-scale", metavar="S", default=None,
                     help="slow the run by S in (0, 1]: speeds and rates x S, durations / S, "
                          "the same paths (formation_mj.pipeline.time_scale)")

    demo = sub.add_parser("demo", help="five Burgers carrying a box on MuJoCo, with video")
    demo.add_argument("--out", metavar="DIR", default="runs/demo",
                      help="output folder (default: runs/demo/)")
    demo.add_argument("--overwrite", action="store_true",
                      help="replace an earlier run in DIR (whole)")
    demo.add_argument("--no-progress", action="store_true", help="no progress bar")
    demo.add_argument("--compare", action="store_true",
                      help="also render two policies side by side on the slippery floor into "
                           "DIR/compare.mp4 (--left and --right)")
    demo.add_argument("--left", default=DEMO_COMPARE["left"], metavar="NAME",
                      help="--compare: the left policy (controller, shipped policy or run folder)")
    demo.add_argument("--right", default=DEMO_COMPARE["right"], metavar="NAME",
                      help="--compare: the right policy")

    sub.add_parser("list", help="robot types, controllers, condition presets and scenarios")
    gap = sub.add_parser("gap", add_help=False,
                         help="every shipped scenario on both backends: the table of what the "
                              "papers' unicycle hides (formation-mj gap --help)")
    gap.add_argument("gap_args", nargs="*", help="the options of formation-mj gap --help")
    check = sub.add_parser("check", help="print a scenario's feasibility report without running")
    check.add_argument("scenario",
                       help="scenario TOML file, or the name of a shipped one (formation-mj list)")
    check.add_argument("--time-scale", metavar="S", default=None,
                       help="check the scenario slowed by S in (0, 1] (see run --time-scale)")
    _add_training_parsers(sub)
    _add_compare_parser(sub)
    _add_tune_parser(sub)
    return parser


def _load(scenario_path: str, time_scale: str | None):
    """The scenario, slowed by ``--time-scale`` when given (`ConfigError` on a bad factor)."""
    from formation_mj.pipeline.scenario import load_scenario

    if time_scale is None:
        return load_scenario(scenario_path), None
    from formation_mj.pipeline.time_scale import check_factor, load_time_scaled

    factor = check_factor(time_scale, "--time-scale")
    return load_time_scaled(scenario_path, factor), factor


def _run(scenario_path: str, backend: str | None, out: str | None, video: bool,
         progress: bool, overwrite: bool, time_scale: str | None = None) -> int:
    from formation_mj.pipeline.output import RunFolder
    from formation_mj.pipeline.runner import run

    scenario, _ = _load(scenario_path, time_scale)
    # The folder is checked before the simulator is built (the loader has checked that the
    # name is one safe folder name); nothing is made until run() has validated the backend,
    # the simulator and the memory.
    folder = RunFolder(out if out is not None else Path("runs") / scenario.name,
                       overwrite=overwrite, field="--out")
    if backend == "both":
        return _run_both(scenario, folder, video, progress)
    result = run(scenario, backend=backend, out_dir=folder, video=video, progress=progress)
    return _exit_status(result, scenario)


def _demo(args) -> int:
    """The demo run; with ``--compare`` then the side-by-side video (its policy checked
    first, so that a missing one is bad input before anything runs)."""
    if args.compare:  # both sides resolved before anything runs: a bad name is bad input
        from formation_mj.studies.side_by_side import resolve_policy

        sides = [resolve_policy(args.left), resolve_policy(args.right)]
        for side in sides:  # one that cannot drive the transport is refused before the demo runs
            side.check_applies({"preset": DEMO_COMPARE["preset"]})
    elif (args.left, args.right) != (DEMO_COMPARE["left"], DEMO_COMPARE["right"]):
        raise ConfigError("--left", "--left and --right choose the pair of --compare; add --compare")
    status = _run(DEMO_SCENARIO, "mujoco", args.out, True, not args.no_progress, args.overwrite)
    if status != 0 or not args.compare:
        return status
    from formation_mj.studies.side_by_side import side_by_side_video

    path = Path(args.out) / "compare.mp4"
    print(f"side by side on the {DEMO_COMPARE['preset']} floor, seed {DEMO_COMPARE['seed']}: "
          f"{sides[0].label} | {sides[1].label} -> {path}")
    summary = side_by_side_video(sides[0], sides[1], path,
                                 seconds=DEMO_COMPARE["seconds"], preset=DEMO_COMPARE["preset"],
                                 seed=DEMO_COMPARE["seed"], progress=not args.no_progress)
    for side in summary["sides"]:
        print(f"  {side['label']}: last mean place error {side['mean_place_error']:.3f} m"
              + (f", ended: {side['end']}" if side.get("end") else ""))
    print(f"wrote {path} ({summary['frames']} frames)")
    return 0


def _exit_status(result, scenario, backend: str = "") -> int:
    where = f" ({backend})" if backend else ""
    if result.interrupted is not None:
        print(f"interrupted by {signal.Signals(result.interrupted).name} at t = "
              f"{result.metrics['simulated_time']:.2f} s; wrote what was recorded to "
              f"{result.out_dir}/", file=sys.stderr)
        return EXIT_SIGNAL_BASE + result.interrupted
    if result.diverged is not None:
        print(f"error: {scenario.source_name}: simulation{where}: {result.diverged}",
              file=sys.stderr)
        return EXIT_DIVERGED
    return 0


COMPARED = ("rms_error", "max_error", "settling_time", "time_to_5cm", "saturated_fraction",
            "real_time_factor")


def _run_both(scenario, folder, video: bool, progress: bool) -> int:
    """The scenario on the ideal unicycle and on contact physics; metrics side by side.

    Both halves are written inside the folder's staging copy, which replaces DIR at the end
    with comparison.json; an interrupted first half skips the second."""
    import json

    from formation_mj.pipeline.runner import build, check_memory, run

    for backend in ("kinematic", "mujoco"):  # validate both before writing anything
        build(scenario, backend)
        check_memory(scenario, backend)
    results = {}
    with folder:
        for backend in ("kinematic", "mujoco"):
            results[backend] = run(scenario, backend=backend, out_dir=folder.part(backend),
                                   video=video, progress=progress)
            if results[backend].interrupted is not None:
                break
        rows = {key: {b: r.metrics.get(key) for b, r in results.items()} for key in COMPARED}
        rows["collisions"] = {b: len(r.collisions) for b, r in results.items()}
        for robot in range(scenario.n_robots):
            for key in ("rms_error", "max_error", "max_abs_v", "max_abs_omega"):
                rows[f"robot_{robot}.{key}"] = {
                    b: r.metrics["robots"][robot][key] if r.metrics.get("robots") else None
                    for b, r in results.items()}
        if scenario.payload is not None:
            rows["payload_dropped"] = {b: r.metrics.get("payload_dropped")
                                       for b, r in results.items()}
        (folder.staging / "comparison.json").write_text(json.dumps(rows, indent=2) + "\n")
        out_dir = folder.commit()
    backends = list(results)
    print(f"{'metric':34s} " + " ".join(f"{b:>12s}" for b in backends))
    for key, values in rows.items():
        cells = [("-" if v is None else f"{v:12.4g}" if isinstance(v, float) else f"{str(v):>12s}")
                 for v in values.values()]
        print(f"{key:34s} " + " ".join(f"{c:>12s}" for c in cells))
    print(f"wrote {out_dir}/: {', '.join(b + '/' for b in backends)}, comparison.json")
    statuses = [_exit_status(r, scenario, b) for b, r in results.items()]
    return max(statuses)


def _check(scenario_path: str, time_scale: str | None = None) -> int:
    scenario, factor = _load(scenario_path, time_scale)
    if factor is not None and factor != 1.0:
        print(f"{scenario.name}: {scenario.warnings[0]}")
    report = scenario.make_controller().feasibility()
    if report is None:
        print(f"{scenario.name}: the controller {scenario.controller_table['name']!r} states no "
              f"feasibility conditions")
        return 0
    print(report.format())
    return 0 if report.ok else 1


def _list() -> int:
    from formation_mj.physics.robots import ROBOTS

    print("robots:")
    for spec in ROBOTS.values():
        print(f"  {spec.name:12s} r = {spec.wheel_radius:g} m, L = {spec.wheel_separation:g} m, "
              f"v_max = {spec.v_max:.3g} m/s, omega_max = {spec.omega_max:.3g} rad/s  "
              f"({spec.description})")
    try:
        from formation_mj.control.controllers import CONTROLLERS

        print("controllers:")
        for name, cls in CONTROLLERS.items():
            print(f"  {name}  {getattr(cls, 'equations', '')}")
    except ImportError:
        pass
    from formation_mj.envs.presets import PRESETS

    print("condition presets:")
    for name, values in PRESETS.items():
        changes = ", ".join(f"{k} = {v:g}" for k, v in values.items()) or "the default Conditions"
        print(f"  {name:20s} {changes}")
    print("scenarios:")
    import tomllib

    for path in shipped_scenarios():
        try:
            description = tomllib.loads(path.read_text()).get("description", "")
        except (OSError, tomllib.TOMLDecodeError):
            description = "(unreadable)"
        print(f"  {path.stem:30s} {description}")
    import json

    from formation_mj.resources import (
        PARAMS_DIR,
        shipped_param_sets,
        shipped_policies,
        shipped_policy_members,
    )

    print("shipped policies (families of training seeds):")
    for name in shipped_policies():
        members = shipped_policy_members(name)
        try:
            config = json.loads((members[0].parent / "manifest.json").read_text())["config"]
            text = (f"{config['env_name']}, {config['total_timesteps']:,} timesteps"
                    + (f", randomize {', '.join(config['env_kwargs']['randomize'])}"
                       if config["env_kwargs"].get("randomize") else ""))
        except (OSError, KeyError, ValueError, TypeError):
            text = ""
        print(f"  {name:30s} {len(members)} seed{'s' if len(members) != 1 else ''}; {text}")
    print("shipped parameter sets (formation-mj tune):")
    for name in shipped_param_sets():
        try:
            table = tomllib.loads((PARAMS_DIR / name / "params.toml").read_text())
            text = f"{table['controller']} on {table.get('task', '?')}: " + ", ".join(
                f"{k} = {v:.4g}" for k, v in table["params"].items())
        except (OSError, KeyError, ValueError, TypeError, tomllib.TOMLDecodeError):
            text = "(unreadable)"
        print(f"  {name:30s} {text}")
    return 0


# --- train / evaluate (formation_mj.rl.training) -----------------------------------------------
def _follow_setups() -> str:
    """The controllers that set follow_v0 up in their own terms, from the registry."""
    from formation_mj.control.controllers import follow_setups

    return ", ".join(follow_setups())


def _add_training_parsers(sub) -> None:
    train = sub.add_parser("train", help="train PPO (stable-baselines3), or MAPPO/IPPO (BenchMARL), on an "
                                         "environment")
    train.add_argument("env", choices=("transport", "tracking", "follow"),
                       help="transport: transport_v0 (PettingZoo, parameter sharing); "
                            "tracking: formation_mj/Tracking-v0 (Gymnasium); follow: follow_v0 "
                            "(PettingZoo, the followers sharing one policy)")
    train.add_argument("--timesteps", type=int, default=200_000,
                       help="total timesteps of the run (with --resume: continue up to this)")
    train.add_argument("--out", metavar="DIR", default=None,
                       help="run folder (default: runs/ppo_<env>/)")
    train.add_argument("--seed", type=int, default=0, help="PPO's and the envs' seed (copy j: SEED + j)")
    train.add_argument("--n-envs", type=int, default=2, help="environment copies")
    train.add_argument("--workers", type=int, default=0,
                       help="worker processes (0: copies run in this process)")
    train.add_argument("--threads", type=int, default=1,
                       help="transport, follow, --workers 0: threads stepping the copies' physics")
    train.add_argument("--seeds", default=None, metavar="S1,S2,...",
                       help="one run per seed into OUT/seed_<s>/ (with --parallel or --ray: at once)")
    train.add_argument("--parallel", type=int, default=0, metavar="N",
                       help="--seeds on N local processes")
    train.add_argument("--ray", nargs="?", const="auto", default=None, metavar="ADDRESS",
                       help="run the --seeds as Ray tasks: --ray alone (or 'auto') on a local Ray, "
                            "--ray ADDRESS on a cluster")
    train.add_argument("--resume", action="store_true",
                       help="continue from the latest checkpoint in --out")
    train.add_argument("--backend", choices=("kinematic", "mujoco"), default=None,
                       help="simulator backend (default: the env's, mujoco)")
    train.add_argument("--preset", default=None, help="condition preset (default: nominal)")
    train.add_argument("--n-robots", type=int, default=None, help="transport: number of robots")
    train.add_argument("--controller", default=None, metavar="NAME",
                       help=f"follow: set the task up in this controller's terms ({_follow_setups()})")
    train.add_argument("--normalize", action="store_true", help="VecNormalize observations "
                                                                "and rewards")
    train.add_argument("--checkpoint-every", type=int, default=None, metavar="N",
                       help="timesteps between checkpoints (what --resume continues from; default 50000; "
                            "benchmarl: env-steps, a multiple of the frames per batch, default: at the end)")
    train.add_argument("--ppo", metavar="JSON", default=None,
                       help='PPO keywords, e.g. \'{"n_steps": 512, "batch_size": 64}\'')
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--library", choices=("sb3", "benchmarl"), default="sb3",
                       help="sb3: PPO, one policy shared by every robot (default); benchmarl: BenchMARL's "
                            "Experiment on transport or follow (the 'benchmarl' extra), --timesteps counting "
                            "env-steps (all robots of one copy), --n-envs the batched copies")
    train.add_argument("--algorithm", choices=("ppo", *BENCHMARL_ALGORITHMS), default=None,
                       help="ppo (sb3; the default there); with --library benchmarl: mappo (centralized "
                            "critic on the env's state; the default) or ippo")
    train.add_argument("--benchmarl", metavar="JSON", default=None,
                       help='--library benchmarl: ExperimentConfig fields, e.g. \'{"lr": 0.0003, '
                            '"on_policy_collected_frames_per_batch": 2000}\'')
    train.add_argument("--task-config", metavar="FILE.yaml", default=None,
                       help="--library benchmarl: the task's keywords (the env's, and threads) over its "
                            "defaults (formation_mj/benchmarl/conf/<env>.yaml)")

    evaluate = sub.add_parser("evaluate", help="evaluate a saved policy (a PPO run or a BenchMARL export)")
    evaluate.add_argument("model", help="run folder (the safe format: policy.json), its policy.json, or an "
                                         "SB3 .zip (with --allow-pickle)")
    evaluate.add_argument("--episodes", type=int, default=10, help="episodes to run")
    evaluate.add_argument("--seed", type=int, default=0, help="episode j is seeded SEED + j")
    evaluate.add_argument("--preset", default=None,
                          help="condition preset (default: the training run's)")
    evaluate.add_argument("--backend", choices=("kinematic", "mujoco"), default=None,
                          help="simulator backend (default: the training run's)")
    evaluate.add_argument("--out", metavar="FILE", default=None,
                          help="JSON result file (default: <run>/evaluation_<preset>_<seed>.json)")
    evaluate.add_argument("--allow-pickle", action="store_true", help=ALLOW_PICKLE_HELP)
    evaluate.add_argument("--video", metavar="FILE.mp4", default=None,
                          help="also render the first episode (seed --seed) into this mp4")


def _env_overrides(args, task: str | None = None) -> dict:
    """The environment keywords the options give; ``--n-robots`` only for transport,
    ``--controller`` only for follow (`ConfigError` otherwise)."""
    keys = {"backend": args.backend, "preset": args.preset,
            "n_robots": getattr(args, "n_robots", None),
            "controller": getattr(args, "controller", None)}
    out = {k: v for k, v in keys.items() if v is not None}
    if task is not None and task != "transport" and "n_robots" in out:
        raise ConfigError("--n-robots", "only the transport environment has --n-robots")
    if task is not None and task != "follow" and "controller" in out:
        raise ConfigError("--controller", "only the follow environment is set up by a controller")
    return out


def _checkpoint_every(args) -> int:
    return 50_000 if args.checkpoint_every is None else args.checkpoint_every


def _json_option(option: str, text: str | None) -> dict:
    """A JSON object given on the command line (`ConfigError` naming ``option`` otherwise)."""
    import json

    if text is None:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ConfigError(option, f"not JSON: {err}") from None
    if not isinstance(value, dict):
        raise ConfigError(option, "expected a JSON object")
    return value


def _seed_list(args) -> list[int]:
    text = args.seeds if args.seeds is not None else str(args.seed)
    try:
        return [int(s) for s in text.split(",")]
    except ValueError:
        raise ConfigError("--seeds", f"expected comma-separated integers, got {text!r}") from None


def _train_benchmarl(args) -> int:
    """``train ENV --library benchmarl [--algorithm mappo|ippo]``: BenchMARL's Experiment
    (`formation_mj.benchmarl.train`), one run folder per seed with --seeds (OUT/seed_<s>/)."""
    if args.env not in ("transport", "follow"):
        raise ConfigError("env", "BenchMARL trains the multi-agent tasks transport and follow, "
                                 f"not {args.env!r}")
    algorithm = args.algorithm or "mappo"
    if algorithm not in BENCHMARL_ALGORITHMS:
        raise ConfigError("--algorithm", f"{algorithm!r} is not a BenchMARL algorithm here; allowed: "
                                         f"{', '.join(BENCHMARL_ALGORITHMS)}")
    for option, given in (("--workers", args.workers), ("--normalize", args.normalize), ("--ppo", args.ppo),
                          ("--ray", args.ray is not None), ("--parallel", args.parallel)):
        if given:
            raise ConfigError(option, "not an option of --library benchmarl (sb3 only)")
    if args.timesteps < 1 or args.n_envs < 1:
        raise ConfigError("--timesteps" if args.timesteps < 1 else "--n-envs", "must be >= 1")
    task = dict(_env_overrides(args, args.env), threads=args.threads)
    if args.task_config is not None:
        import yaml

        path = Path(args.task_config)
        try:
            loaded = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as err:
            raise ConfigError("--task-config", f"{path}: cannot read a YAML table ({err})") from None
        if not isinstance(loaded, dict):
            raise ConfigError("--task-config", f"{path}: expected a table of keywords")
        task = {**loaded, **task}
    experiment = {"max_n_frames": args.timesteps, "on_policy_n_envs_per_worker": args.n_envs,
                  **_json_option("--benchmarl", args.benchmarl)}
    if args.checkpoint_every is not None:
        experiment["checkpoint_interval"] = args.checkpoint_every
    from formation_mj.benchmarl.train import train

    out = Path(args.out) if args.out is not None else Path("runs") / f"{algorithm}_{args.env}"
    seeds = _seed_list(args)
    if args.resume and len(seeds) > 1:
        raise ConfigError("--resume", "resume one seed's run folder at a time (--out OUT/seed_<s>)")
    for seed in seeds:
        folder = out / f"seed_{seed}" if args.seeds is not None else out
        record = train(args.env, algorithm, folder, seed=seed, task_overrides=task,
                       experiment_overrides=experiment, resume=args.resume)
        curve = record["collection_return"] or [float("nan")]
        print(f"{algorithm} on {args.env}, seed {seed}: {record['frames']} env-steps in "
              f"{record['wall_s']:.0f} s; mean return {curve[0]:.4g} -> {curve[-1]:.4g}; "
              f"marl-eval JSON: {record['marl_eval_json']}")
    return 0


def _train(args) -> int:
    if args.library == "benchmarl":
        return _train_benchmarl(args)
    if args.algorithm not in (None, "ppo"):
        raise ConfigError("--algorithm", f"{args.algorithm} trains with --library benchmarl; sb3 trains ppo")
    for option, given in (("--benchmarl", args.benchmarl), ("--task-config", args.task_config)):
        if given is not None:
            raise ConfigError(option, "an option of --library benchmarl")
    from formation_mj.rl.training import train_ppo

    env_kwargs = _env_overrides(args, args.env)
    ppo_kwargs = None
    if args.ppo is not None:
        import json

        try:
            ppo_kwargs = json.loads(args.ppo)
        except json.JSONDecodeError as err:
            raise ConfigError("--ppo", f"not JSON: {err}") from None
        if not isinstance(ppo_kwargs, dict):
            raise ConfigError("--ppo", "expected a JSON object of PPO keywords")
    out = Path(args.out) if args.out is not None else Path("runs") / f"ppo_{args.env}"
    if args.seeds is not None or args.ray is not None or args.parallel:
        return _train_seeds(args, out, env_kwargs, ppo_kwargs)
    model = train_ppo(args.env, args.timesteps, out, seed=args.seed, n_envs=args.n_envs,
                      n_workers=args.workers, threads=args.threads, env_kwargs=env_kwargs, resume=args.resume,
                      ppo_kwargs=ppo_kwargs, progress=not args.no_progress,
                      checkpoint_every=_checkpoint_every(args), normalize=args.normalize)
    print(f"trained {model.num_timesteps} timesteps; model: {out / 'model.zip'}")
    return 0


def _train_seeds(args, out: Path, env_kwargs: dict, ppo_kwargs) -> int:
    """``train --seeds 0,1,2 [--parallel N | --ray [ADDRESS]]``: one run per seed into
    OUT/seed_<s>/ (`formation_mj.rl.training.train_seeds`)."""
    from formation_mj.rl.training import train_seeds

    if args.resume:
        raise ConfigError("--resume", "resume one seed's run folder at a time (--out OUT/seed_<s>)")
    if args.ray is not None and args.parallel:
        raise ConfigError("--parallel", "use --parallel (local processes) or --ray, not both")
    if args.parallel < 0:
        raise ConfigError("--parallel", f"{args.parallel} must be >= 0")
    seeds = _seed_list(args)
    records = train_seeds(args.env, args.timesteps, out, seeds, ray=args.ray, parallel=args.parallel,
                          n_envs=args.n_envs, n_workers=args.workers, threads=args.threads,
                          env_kwargs=env_kwargs, ppo_kwargs=ppo_kwargs,
                          checkpoint_every=_checkpoint_every(args), normalize=args.normalize)
    print(f"trained {len(records)} seeds into {out}/seed_<s>/; summary: {out / 'seeds.json'}")
    return 0


def _evaluation_file(args, result: dict) -> Path:
    """Where ``evaluate`` writes: --out, or the model's run folder (the folder of
    train_config.json; checkpoints lie one below it)."""
    if args.out is not None:
        return Path(args.out)
    model = Path(result["model"])
    run_dir = model.parent
    if not (run_dir / "train_config.json").exists() and (run_dir.parent / "train_config.json").exists():
        run_dir = run_dir.parent
    preset = result.get("env_kwargs", {}).get("preset", "nominal")
    backend = f"_{args.backend}" if args.backend else ""
    return run_dir / f"evaluation_{preset}{backend}_{args.seed}.json"


def _evaluate(args) -> int:
    import json

    from formation_mj.rl.training import evaluate_sb3

    if args.episodes < 1:
        raise ConfigError("--episodes", f"{args.episodes} must be >= 1")
    if args.out is not None and Path(args.out).is_dir():
        raise ConfigError("--out", f"{args.out} is a folder; give a file name")
    if args.video is not None and (Path(args.video).suffix.lower() != ".mp4" or Path(args.video).is_dir()):
        raise ConfigError("--video", f"{args.video}: expected an .mp4 file to write")
    result = evaluate_sb3(args.model, episodes=args.episodes, seed=args.seed,
                          env_overrides=_env_overrides(args), allow_pickle=args.allow_pickle,
                          video=args.video)
    path = _evaluation_file(args, result)
    try:
        from formation_mj.pipeline.output import written_aside

        path.parent.mkdir(parents=True, exist_ok=True)
        with written_aside(path) as partial:  # whole or not at all
            partial.write_text(json.dumps(result, indent=2, default=lambda o: o.tolist()
                                          if hasattr(o, "tolist") else str(o)) + "\n")
    except OSError as err:
        raise ConfigError("--out", f"{path}: cannot write ({err.strerror})") from None
    rows = [("episodes", result["episodes"]), ("mean return", result["mean_return"]),
            ("std return", result["std_return"]), ("mean length", result["mean_length"]),
            ("mean rms error [m]", result["mean_rms_error"]),
            ("worst max error [m]", result["worst_max_error"]),
            ("mean saturated fraction", result["mean_saturated_fraction"]),
            ("mean settling time [s]", result["mean_settling_time"]),
            ("terminated / truncated", f"{result['terminated']} / {result['truncated']}")]
    if "payload_dropped" in result:
        rows.append(("payload dropped", f"{result['payload_dropped']} of {result['episodes']}"))
    print(f"{result['env']} {result.get('env_kwargs', {})}, seeds {args.seed}..."
          f"{args.seed + args.episodes - 1}")
    for name, value in rows:
        text = "-" if value is None else f"{value:.4g}" if isinstance(value, float) else str(value)
        print(f"  {name:26s} {text}")
    print(f"wrote {path}")
    return 0


# --- compare (formation_mj.studies.compare) ---------------------------------------------------------
def _add_compare_parser(sub) -> None:
    compare = sub.add_parser("compare", help="compare policies over a grid of conditions")
    compare.add_argument("--task", choices=("transport", "tracking", "follow"), required=True,
                         help="transport_v0, Tracking-v0 or follow_v0")
    compare.add_argument("--policies", default=None,
                         help="comma-separated NAME or LABEL=NAME: controller names, shipped parameter "
                              "sets (formation-mj list), shipped policies (a family of seeds is one "
                              "row), model files / run folders (default: s000_saturated_tracking "
                              "unless --policy-file is given)")
    compare.add_argument("--policy-file", metavar="FILE", default=None,
                         help="TOML file of [[policy]] tables: label, controller or model, params = "
                              "{...}, observe = 'truth' | 'observations' (formation_mj.studies.contestants)")
    compare.add_argument("--grid", action="append", default=[], metavar="FIELD=V1,V2",
                         help="a grid axis (repeatable): a Conditions or channel field, preset, "
                              "or randomize.FIELD=LOW:HIGH,...; default floor_friction="
                              "1.0,0.3,0.1,0.05 x voltage_scale=1.0,0.7,0.5,0.35")
    compare.add_argument("--grid-file", metavar="FILE", default=None,
                         help="TOML file with a [grid] table of axes (--grid axes win)")
    compare.add_argument("--episodes", type=int, default=10, help="episodes per cell (default: 10)")
    compare.add_argument("--seed", type=int, default=0,
                         help="episode j of every cell and policy is seeded SEED + j (default: 0)")
    compare.add_argument("--max-steps", type=int, default=None,
                         help="stop every episode after this many steps: the horizon (quick looks)")
    compare.add_argument("--out", metavar="DIR", default=None,
                         help="output folder (default: runs/compare_<task>/); an interrupted "
                              "comparison resumes there")
    compare.add_argument("--baseline", default=None,
                         help="policy the difference heatmaps are drawn against (default: the first "
                              "analytical controller)")
    compare.add_argument("--workers", type=int, default=0,
                         help="worker processes (0: in this process)")
    compare.add_argument("--ray", nargs="?", const="auto", default=None, metavar="ADDRESS",
                         help="run the tasks as Ray tasks: --ray alone (or 'auto') on a local Ray, "
                              "--ray ADDRESS on a cluster")
    compare.add_argument("--backend", choices=("kinematic", "mujoco"), default=None,
                         help="simulator backend under the grid (default: the env's, mujoco)")
    compare.add_argument("--preset", default=None, help="condition preset under the grid")
    compare.add_argument("--n-robots", type=int, default=None, help="transport: number of robots")
    compare.add_argument("--controller", default=None, metavar="NAME",
                         help=f"follow: set the task up in this controller's terms ({_follow_setups()})")
    compare.add_argument("--video", metavar="CELL", default=None,
                         help="transport: after the comparison, render one episode of CELL (its index "
                              "or FIELD=VALUE,...) for two policies side by side into DIR/video_c<CELL>.mp4")
    compare.add_argument("--video-policies", metavar="A,B", default=None,
                         help="the two policies of --video (labels; default: the first learned and "
                              "the first analytical)")
    compare.add_argument("--video-episode", type=int, default=0, metavar="J",
                         help="the episode of --video (default: 0, seeded SEED + J)")
    compare.add_argument("--allow-pickle", action="store_true", help=ALLOW_PICKLE_HELP)
    compare.add_argument("--no-progress", action="store_true", help="no progress bar")


def _compare(args) -> int:
    from formation_mj.studies import compare

    env_kwargs = _env_overrides(args, args.task)
    if args.workers < 0:
        raise ConfigError("--workers", f"{args.workers} must be >= 0")
    if args.ray is not None and args.workers:
        raise ConfigError("--workers", "give either --workers or --ray")
    axes = compare.load_grid_file(args.grid_file) if args.grid_file else []
    given = compare.parse_grid_options(args.grid)
    names = {name for name, _ in given}
    axes = [a for a in axes if a[0] not in names] + given
    grid = compare.make_grid(axes or None, where="--grid ")
    policies = args.policies if args.policies is not None else \
        ("" if args.policy_file else "s000_saturated_tracking")
    out = Path(args.out) if args.out is not None else Path("runs") / f"compare_{args.task}"
    comparison = compare.prepare(args.task, [policies] if policies else [], grid, out=out,
                                 episodes=args.episodes, seed=args.seed, max_steps=args.max_steps,
                                 env_kwargs=env_kwargs, baseline=args.baseline, policy_file=args.policy_file,
                                 allow_pickle=args.allow_pickle)
    video = None
    if args.video is not None:
        video = comparison.video_plan(args.video, args.video_policies, args.video_episode)
    elif args.video_policies is not None:
        raise ConfigError("--video-policies", "only with --video CELL")
    cells = len(comparison.cells)
    print(f"compare {len(comparison.labels)} policies ({len(comparison.policies)} with every seed) x "
          f"{cells} cells x {args.episodes} episodes on {args.task} into {out}/")
    result = comparison.run(workers=args.workers, ray=args.ray, progress=not args.no_progress)
    print(f"computed {len(result.computed)} tasks, reused {len(result.reused)}; wrote "
          f"{out}/report.md, episodes.csv, cells.csv, comparisons.csv, heatmaps/")
    if video is not None:
        summary = comparison.render_video(video, progress=not args.no_progress)
        for side in summary["sides"]:
            print(f"  {side['label']}: {side['end'] or 'ran to the end'}, mean place error "
                  f"{side['mean_place_error']:.3f} m at t = {side['t_end']:.1f} s")
        print(f"wrote {summary['out']}")
    return 0


# --- tune (formation_mj.studies.tune) -----------------------------------------------------------------
def _add_tune_parser(sub) -> None:
    tune = sub.add_parser("tune", help="tune an analytical controller's parameters with Optuna")
    tune.add_argument("controller", help="a registered controller (formation-mj list)")
    tune.add_argument("--task", choices=("transport", "follow", "tracking"), required=True,
                      help="the env the controller is tuned in")
    tune.add_argument("--grid", action="append", default=[], metavar="FIELD=V1,V2",
                      help="a grid axis of the conditions tuned on (repeatable; default "
                           "floor_friction=1.0,0.1 x voltage_scale=1.0,0.5)")
    tune.add_argument("--grid-file", metavar="FILE", default=None, help="TOML [grid] table (as compare's)")
    tune.add_argument("--trials", type=int, default=40, help="Optuna trials (default: 40; trial 0 is the "
                                                             "paper's set)")
    tune.add_argument("--episodes", type=int, default=2, help="episodes per cell and trial (default: 2)")
    tune.add_argument("--seed", type=int, default=10_000,
                      help="trial episodes are seeded SEED + j, and the sampler SEED (default: 10000, "
                           "disjoint from compare's 0 ...)")
    tune.add_argument("--params", default=None, metavar="P1,P2",
                      help="the parameters to tune (default: every one with a search range)")
    tune.add_argument("--error-metric", default="rms_error",
                      choices=("rms_error", "max_error", "time_to_5cm"),
                      help="the objective's error term (default: rms_error)")
    tune.add_argument("--max-steps", type=int, default=None, help="shorter episodes (quick looks)")
    tune.add_argument("--workers", type=int, default=0,
                      help="worker processes per trial (0: in this process)")
    tune.add_argument("--out", metavar="DIR", default=None,
                      help="output folder (default: runs/tune_<controller>/)")
    tune.add_argument("--backend", choices=("kinematic", "mujoco"), default=None,
                      help="simulator backend (default: the env's, mujoco)")
    tune.add_argument("--preset", default=None, help="condition preset under the grid")
    tune.add_argument("--controller-setup", dest="controller_setup", default=None, metavar="NAME",
                      help=f"follow: set the task up in this controller's terms ({_follow_setups()}; "
                           "default: follow_v0's defaults, the l-psi column behind a random path)")
    tune.add_argument("--no-progress", action="store_true", help="no progress bar")


def _tune(args) -> int:
    from formation_mj.studies import compare
    from formation_mj.studies.tune import tune

    env_kwargs = {k: v for k, v in (("backend", args.backend), ("preset", args.preset)) if v is not None}
    if args.task == "follow" and args.controller_setup is not None:
        env_kwargs["controller"] = args.controller_setup
    elif args.controller_setup is not None:
        raise ConfigError("--controller-setup", "only the follow environment is set up by a controller")
    if args.workers < 0:
        raise ConfigError("--workers", f"{args.workers} must be >= 0")
    axes = compare.load_grid_file(args.grid_file) if args.grid_file else []
    given = compare.parse_grid_options(args.grid)
    names = {name for name, _ in given}
    axes = [a for a in axes if a[0] not in names] + given
    params = None if args.params is None else [p.strip() for p in args.params.split(",") if p.strip()]
    out = Path(args.out) if args.out is not None else Path("runs") / f"tune_{args.controller}"
    record = tune(args.controller, args.task, out=out, trials=args.trials, episodes=args.episodes,
                  grid=axes or None, seed=args.seed, params=params, max_steps=args.max_steps,
                  env_kwargs=env_kwargs, error_metric=args.error_metric, workers=args.workers,
                  progress=not args.no_progress, command=" ".join(["formation-mj", *sys.argv[1:]]))
    best, paper = record["best"], record["paper"]
    print(f"paper's set: success {paper['success']:.2f}, {record['error_metric']} {paper['error']:.4g}, "
          f"energy {paper['energy']:.3g} J; {paper['guarantee']}")
    print(f"best of {record['trials']} trials (#{best['trial']}): success {best['success']:.2f}, "
          f"{record['error_metric']} {best['error']:.4g}, energy {best['energy']:.3g} J; "
          f"{record['tuned_guarantee']}")
    print("  " + ", ".join(f"{k} = {v:.4g}" for k, v in best["params"].items()))
    print(f"wrote {out}/params.toml, trials.csv, tuning.json ({record['wall_s']:.0f} s)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["gap"]:  # its own parser, errors and exit statuses
        from formation_mj.studies import gap

        return gap.main(argv[1:])
    args = _parser().parse_args(argv)
    try:
        if args.command == "run":
            return _run(args.scenario, args.backend, args.out, args.video, not args.no_progress,
                        args.overwrite, args.time_scale)
        if args.command == "demo":
            return _demo(args)
        if args.command in ("train", "evaluate"):
            return _train(args) if args.command == "train" else _evaluate(args)
        if args.command == "compare":
            return _compare(args)
        if args.command == "tune":
            return _tune(args)
        if args.command == "check":
            return _check(args.scenario, args.time_scale)
        return _list()
    except ConfigError as err:
        print("error: " + " ".join(str(err).splitlines()), file=sys.stderr)
        return EXIT_BAD_INPUT
    except ModuleNotFoundError as err:
        extra = OPTIONAL_MODULES.get((err.name or "").split(".")[0])
        if extra is None:
            raise
        print(f"error: {args.command} needs {err.name}, which is in the {extra!r} extra: "
              f"pip install 'formation-mj[{extra}]' (torch first: pip install torch==2.13.0)",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # `formation-mj list | head`: the reader left, as for any tool
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit's flush
        return EXIT_SIGNAL_BASE + signal.SIGPIPE
    except OSError as err:
        if err.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        # a full disk under a writer that keeps nothing half-made (a video, an evaluation)
        print(f"error: {err.filename or 'output'}: cannot write there ({err.strerror}); nothing of it "
              f"was kept", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:  # Ctrl-C outside a run's loop (loading, building): no traceback
        print("interrupted", file=sys.stderr)
        return EXIT_SIGNAL_BASE + signal.SIGINT


if __name__ == "__main__":
    raise SystemExit(main())
