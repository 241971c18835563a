"""The gap the papers' unicycle hides: every shipped scenario on both backends, one table.

The papers (seeds 000–002) test their controllers on the ideal unicycle — the
``kinematic`` backend, which reproduces their figures. The ``mujoco`` backend puts the same
controller, gains and start on contact physics: saturated DC motors with back-EMF, wheel
slip, castor drag, bodies that collide. `gap_table` runs each scenario on both, through the
ordinary run loop (`formation_mj.pipeline.runner.run`, nothing written per run), and keeps
one row per scenario × backend; `write_gap` writes the rows as ``gap.csv`` and ``gap.md``.
From the command line (exit 2 with one ``error: …`` line on bad input, nothing written)::

    python -m formation_mj.studies.gap --out runs/gap [--overwrite] --workers 2 [--duration S]
        [--physics-timestep S] [SCENARIO ...]

``--physics-timestep`` runs the mujoco rows at that MuJoCo step instead of each scenario's
own (its ``[conditions] physics_timestep``, 5 ms by default): the paper scenarios' figures
at the envs' 10 ms. A scenario whose loops do not divide into it gets ``cannot run``.

Row fields (units in the names; `COLUMNS` in order; None — an empty CSV cell — where a
figure does not exist: a run that could not start has none, ``time_to_5cm_s`` is None when
the run ends outside 5 cm, the gap is None on kinematic rows):

- ``scenario``, ``file``, ``source`` (``seed 000`` … from the file name ``sNNN_*``; any other
  shipped file, i.e. ``transport_pentagon``, is ``demo``), ``backend``, ``n_robots``;
- ``status``: ``ok`` (completed), ``diverged`` (the physics blew up: the figures cover the
  records before it), ``cannot run`` (the scenario is refused on this backend: `ConfigError`
  at set-up, the message in ``note``) or ``failed`` (any other exception, in ``note``: a bug
  to report, never a crash of the whole table);
- ``duration_s`` the time asked for, ``simulated_s`` the time reached;
- ``rms_error_m``, ``max_error_m``: RMS and max of the place error over the last half of the
  run (`formation_mj.pipeline.metrics`: RMS over all robots, max of the worst robot);
  ``final_error_m``: the worst robot's place error at the last record;
- ``time_to_5cm_s``: when the last robot came within 5 cm of its place for good;
- ``saturated_fraction``: the mean over robots of the fraction of steps with a saturated
  motor (0–1), as each backend reports it (``Simulator.motor_saturated``) — which is not
  the same thing on both: on kinematic, a command that asks a wheel for more than its
  ``wheel_speed_limit`` (the ideal unicycle then applies it anyway); on mujoco, the drive
  voltage at the battery clamp (the firmware's wheel-speed clamp is not counted);
- ``over_limit_fraction``: the same measure on both backends, from the recorded commands:
  the mean over robots of the fraction of steps whose commanded (v, ω) asks a wheel for
  more than its ``wheel_speed_limit``, |v ∓ ωL/2|/r (what the firmware clamps on mujoco);
- ``max_abs_omega_rad_s``: the largest measured |ω| of any robot; ``max_abs_cmd_omega_rad_s``
  the largest the controller asked for (before saturation);
- ``collisions``: number of contact intervals (robot–robot, robot–obstacle),
  ``first_collision_s`` the earliest start; ``diverged_s`` when the physics blew up;
- ``payload``: ``held``, ``dropped at T s``, ``not simulated`` (kinematic) or empty;
- ``gap_rms_error_m``, ``gap_final_error_m``: mujoco − kinematic of the two errors, on the
  mujoco row, when both runs completed (a diverged run's errors are not over the same
  window, so no gap is given for it);
- ``note``: the divergence, the refusal, or the scenario's warnings.

The rows are deterministic: each run starts from the scenario's seed in a fresh
controller and simulator, and with ``workers`` > 0 the runs go to that many processes
(``spawn``ed: no MuJoCo state is forked) but the rows come back in the same order with the
same numbers — wall times are deliberately not part of them.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import os
import re
import signal
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, TextIO

from formation_mj.errors import ConfigError
from formation_mj.pipeline.output import RunFolder
from formation_mj.processes import run_tasks
from formation_mj.resources import shipped_scenarios

BACKENDS_COMPARED = ("kinematic", "mujoco")
GAP_FILES = ("gap.csv", "gap.md")
PARTIAL_TAG = ".partial-"
MAX_WORKERS = 64
MAX_DURATION = 1.0e5  # s, as a scenario file's duration
EXIT_BAD_INPUT = 2
EXIT_SIGNAL_BASE = 128
COLUMNS = ("scenario", "file", "source", "backend", "n_robots", "status", "duration_s",
           "simulated_s", "rms_error_m", "max_error_m", "final_error_m", "time_to_5cm_s",
           "saturated_fraction", "over_limit_fraction", "max_abs_omega_rad_s", "max_abs_cmd_omega_rad_s",
           "collisions", "first_collision_s", "diverged_s", "payload", "gap_rms_error_m",
           "gap_final_error_m", "note")
_SEED = re.compile(r"^s(\d{3})_")
# relative cost of one robot-step (for the order in which runs are handed to workers only)
_COST = {"kinematic": 1.0, "mujoco": 20.0}


class GapInterrupted(Exception):
    """A run of the table was stopped by SIGINT/SIGTERM (``signum``): no table is made."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"interrupted by {signal.Signals(signum).name}")

    def __reduce__(self):  # it crosses from a worker process
        return (GapInterrupted, (self.signum,))


def source_of(path: str | Path) -> str:
    """``seed NNN`` for a paper's scenario file ``sNNN_*.toml``, else ``demo``."""
    match = _SEED.match(Path(path).name)
    return f"seed {match.group(1)}" if match else "demo"


# --- one run ----------------------------------------------------------------------------
def _empty_row(scenario, path: Path, backend: str, duration: float) -> dict[str, Any]:
    row = dict.fromkeys(COLUMNS)
    row.update(scenario=scenario.name, file=path.name, source=source_of(path), backend=backend,
               n_robots=scenario.n_robots, duration_s=duration, collisions=None, note="")
    return row


def _payload_text(metrics: dict[str, Any]) -> str | None:
    if metrics.get("payload_simulated") is False:
        return "not simulated"
    if "payload_dropped" in metrics:
        when = metrics.get("payload_drop_time")
        return f"dropped at {when:.2f} s" if metrics["payload_dropped"] else "held"
    return None


def over_limit_fraction(cmd, robots) -> float:
    """Mean over robots of the fraction of steps in which the commanded (v, ω) [T, N, 2]
    asks a wheel for more than the robot's ``wheel_speed_limit`` [rad/s]:
    |v ∓ ω L/2| / r > limit (the unicycle's wheel speeds, seed 001 (3.2))."""
    import numpy as np

    cmd = np.asarray(cmd, dtype=float)
    if cmd.size == 0:
        return 0.0
    r = np.array([s.wheel_radius for s in robots])
    half = np.array([s.wheel_separation / 2.0 for s in robots])
    limit = np.array([s.wheel_speed_limit for s in robots])
    v, w = cmd[..., 0], cmd[..., 1]
    wheel = np.maximum(np.abs(v - w * half), np.abs(v + w * half)) / r
    return float(np.mean(np.mean(wheel > limit, axis=0)))


def _row_of(result, row: dict[str, Any]) -> dict[str, Any]:
    """Fill ``row`` from a `RunResult`."""
    m = result.metrics
    robots = m.get("robots") or []
    row["simulated_s"] = round(float(m.get("simulated_time", 0.0)), 9)
    if robots:
        row.update(rms_error_m=float(m["rms_error"]), max_error_m=float(m["max_error"]),
                   final_error_m=max(float(r["final_error"]) for r in robots),
                   time_to_5cm_s=m["time_to_5cm"],
                   saturated_fraction=float(m["saturated_fraction"]),
                   over_limit_fraction=over_limit_fraction(result.records["cmd"],
                                                           result.scenario.robots),
                   max_abs_omega_rad_s=max(float(r["max_abs_omega"]) for r in robots),
                   max_abs_cmd_omega_rad_s=max(float(r["max_abs_cmd_omega"]) for r in robots))
    row["collisions"] = len(result.collisions)
    row["first_collision_s"] = (min(float(c["t_start"]) for c in result.collisions)
                                if result.collisions else None)
    row["payload"] = _payload_text(m)
    notes = list(m.get("warnings") or [])
    if result.diverged is not None:
        row["status"] = "diverged"
        row["diverged_s"] = round(float(result.diverged.time), 9)
        notes.insert(0, str(result.diverged))
    else:
        row["status"] = "ok"
    row["note"] = "; ".join(notes)
    return row


def _job(path: str, backend: str, duration: float | None,
         physics_timestep: float | None = None) -> dict[str, Any]:
    """One scenario on one backend → its row. Runs in a worker process (or in place).

    Raises `GapInterrupted` when a signal stopped the run (its figures would cover part of
    it); every other failure becomes the row's ``status`` and ``note``.
    """
    from formation_mj.pipeline.runner import run
    from formation_mj.pipeline.scenario import load_scenario

    file = Path(path)
    scenario = load_scenario(file)
    if duration is not None and duration < scenario.duration:
        scenario = scenario.replace(duration=float(duration))
    row = _empty_row(scenario, file, backend, scenario.duration)
    try:
        if physics_timestep is not None and backend == "mujoco":
            scenario = scenario.replace(conditions=scenario.conditions.replace(
                physics_timestep=physics_timestep))
        result = run(scenario, backend=backend, progress=False, verbose=False)
    except ConfigError as err:
        row.update(status="cannot run", note=" ".join(str(err).splitlines()))
        return row
    except Exception as err:  # noqa: BLE001 - the table reports it instead of dying
        row.update(status="failed", note=f"{type(err).__name__}: "
                                         f"{' '.join(str(err).splitlines())}")
        return row
    if result.interrupted is not None:
        raise GapInterrupted(result.interrupted)
    return _row_of(result, row)


def _task(spec: dict[str, Any]) -> dict[str, Any]:
    """`_job` as a task of `formation_mj.processes.run_tasks`: the spec's index with its row."""
    return {"index": spec["index"],
            "row": _job(spec["path"], spec["backend"], spec["duration"], spec["physics_timestep"])}


# --- the table --------------------------------------------------------------------------
def _check_duration(duration: float | None) -> float | None:
    if duration is None:
        return None
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) \
            or not math.isfinite(duration) or not 0.0 < duration <= MAX_DURATION:
        raise ConfigError("--duration", f"{duration!r} is not a time in (0, {MAX_DURATION:g}] s")
    return float(duration)


def _check_workers(workers: int) -> int:
    if isinstance(workers, bool) or not isinstance(workers, int) \
            or not 0 <= workers <= MAX_WORKERS:
        raise ConfigError("--workers", f"{workers!r} is not a whole number of processes in "
                                       f"[0, {MAX_WORKERS}] (0: run in this process)")
    return workers


def _resolve(scenarios: Iterable[str | Path] | None) -> list[Path]:
    """The scenario files (all shipped ones by default), each loaded once here so that a bad
    file is refused before any run."""
    from formation_mj.pipeline.scenario import load_scenario, resolve_scenario

    if scenarios is None:
        paths = shipped_scenarios()
    else:
        if isinstance(scenarios, (str, Path)):
            scenarios = [scenarios]
        paths = [resolve_scenario(s) for s in scenarios]
    if not paths:
        raise ConfigError("scenarios", "no scenario to run")
    for path in paths:
        load_scenario(path)
    return [Path(os.path.abspath(p)) for p in paths]


def _add_gaps(rows: list[dict[str, Any]]) -> None:
    """mujoco − kinematic of the errors, on the mujoco row, where both runs completed."""
    by_key = {(r["file"], r["backend"]): r for r in rows}
    for row in rows:
        if row["backend"] != "mujoco":
            continue
        base = by_key.get((row["file"], "kinematic"))
        if base is None or row["status"] != "ok" or base["status"] != "ok":
            continue
        for key in ("rms_error_m", "final_error_m"):
            if row[key] is not None and base[key] is not None:
                row[f"gap_{key}"] = row[key] - base[key]


def _cost(path: Path, backend: str, duration: float | None) -> float:
    from formation_mj.pipeline.scenario import load_scenario

    s = load_scenario(path)
    steps = s.n_steps if duration is None else min(s.n_steps, duration / s.control_dt)
    return steps * s.n_robots * _COST.get(backend, 1.0)


def _check_timestep(physics_timestep: float | None) -> float | None:
    if physics_timestep is None:
        return None
    from formation_mj.physics.conditions import Conditions

    try:
        return Conditions(physics_timestep=physics_timestep).physics_timestep
    except (ConfigError, TypeError) as err:
        message = err.message if isinstance(err, ConfigError) else str(err)
        raise ConfigError("--physics-timestep", message) from None


def gap_table(scenarios: Iterable[str | Path] | None = None, duration: float | None = None,
              workers: int = 0, *, log: TextIO | None = None,
              physics_timestep: float | None = None) -> list[dict[str, Any]]:
    """Run each scenario on both backends; one row per scenario × backend (module docstring).

    Args:
        scenarios: scenario files or shipped names; default every shipped scenario
            (`formation_mj.resources.shipped_scenarios`).
        duration: shorten every run to at most this many seconds (tests, quick looks); None
            runs each scenario for its own duration.
        workers: run in this many processes (0: one after the other in this process); the
            rows are the same either way.
        log: where to print one line per finished run (None: nowhere).
        physics_timestep: the MuJoCo step [s] of the mujoco rows (None: each scenario's).

    Rows come in scenario order, kinematic before mujoco. Raises `ConfigError` on bad input
    (before any run) and `GapInterrupted` when a signal stopped a run.
    """
    duration = _check_duration(duration)
    workers = _check_workers(workers)
    physics_timestep = _check_timestep(physics_timestep)
    paths = _resolve(scenarios)
    jobs = [(str(p), b, duration) for p in paths for b in BACKENDS_COMPARED]
    rows: list[dict[str, Any] | None] = [None] * len(jobs)
    start = time.perf_counter()

    def done(i: int, row: dict[str, Any]) -> None:
        rows[i] = row
        if log is not None:
            finished = sum(r is not None for r in rows)
            print(f"[{finished}/{len(jobs)}] {row['scenario']} on {row['backend']}: "
                  f"{row['status']} ({time.perf_counter() - start:.0f} s)", file=log, flush=True)

    specs: list[dict[str, Any]] = [{"index": i, "path": path, "backend": backend, "duration": duration,
                                    "physics_timestep": physics_timestep}
                                   for i, (path, backend, duration) in enumerate(jobs)]
    if workers:  # longest runs first, so that the workers finish together; the rows keep job order
        specs.sort(key=lambda spec: -_cost(Path(spec["path"]), spec["backend"], duration))
    from formation_mj.studies.gap import _task  # by its import name, also under ``python -m``

    # Workers end with this process by SIGKILL: a scenario run's SIGTERM handler would only
    # end the run and leave the worker waiting for the dead parent's next one (a gap run
    # writes nothing, so nothing is left half-made); on an interrupt here they are stopped.
    run_tasks(_task, specs, lambda result: done(result["index"], result["row"]), workers=workers,
              on_parent_death=signal.SIGKILL, stop_on_error=True)
    filled = [row for row in rows if row is not None]
    assert len(filled) == len(rows)  # done() filled every job's row
    _add_gaps(filled)
    return filled


# --- the files --------------------------------------------------------------------------
def _sig(x: float, digits: int = 3) -> str:
    """``x`` with ``digits`` significant digits, without an exponent from 1e-4 up (117,
    2.54, 0.0341; 1.0e-13)."""
    if x == 0 or not math.isfinite(x):
        return f"{x:g}"
    if abs(x) < 1e-4:
        return f"{x:.1e}"
    x = float(f"{x:.{digits}g}")  # 9.9999 -> 10.0 before the decimals are chosen
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(x))))
    return f"{x:.{decimals}f}"


def _mm(x: float | None, signed: bool = False) -> str:
    if x is None:
        return "—"
    text = _sig(1000.0 * x)
    return f"+{text}" if signed and x > 0 else text


def _percent(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f}"


def _cell_time(x: float | None, none: str = "never") -> str:
    return none if x is None else f"{x:.2f}"


MD_HEADER = ("scenario", "source", "backend", "status", "RMS error [mm]", "final error [mm]",
             "time to 5 cm [s]", "saturated [% of steps]", "cmd over wheel limit [% of steps]",
             "max \\|ω\\| [rad/s]",
             "collisions (first at [s])", "diverged at [s]", "gap RMS [mm]", "gap final [mm]")


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as one Markdown table (errors in mm, times in s; the gap = mujoco −
    kinematic on the mujoco row), without notes."""
    lines = ["| " + " | ".join(MD_HEADER) + " |", "|" + " --- |" * len(MD_HEADER)]
    for r in rows:
        ran = r["status"] in ("ok", "diverged")
        coll = "—" if r["collisions"] is None else str(r["collisions"]) + (
            f" ({r['first_collision_s']:.2f})" if r["collisions"] else "")
        cells = [
            f"`{r['scenario']}`", r["source"], r["backend"], r["status"],
            _mm(r["rms_error_m"]), _mm(r["final_error_m"]),
            _cell_time(r["time_to_5cm_s"]) if ran else "—",
            _percent(r["saturated_fraction"]), _percent(r["over_limit_fraction"]),
            _sig(r["max_abs_omega_rad_s"]) if r["max_abs_omega_rad_s"] is not None else "—",
            coll, _cell_time(r["diverged_s"], "no") if ran else "—",
            _mm(r["gap_rms_error_m"], True), _mm(r["gap_final_error_m"], True),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _markdown(rows: Sequence[dict[str, Any]]) -> str:
    durations = sorted({(r["scenario"], r["duration_s"]) for r in rows})
    text = ["# The gap the papers' unicycle hides", "",
            "Each scenario on the papers' ideal unicycle (`kinematic`) and on contact physics "
            "(`mujoco`), same controller, gains and start. Errors: a robot's distance to its "
            "place; RMS and max over the last half of the run (RMS over all robots), final = "
            "the worst robot at the last record. Time to 5 cm: when the last robot came "
            "within 5 cm for good. Saturated: mean over robots of the steps with a saturated "
            "motor as the backend reports it (kinematic: a wheel asked beyond its limit; "
            "mujoco: the voltage at the battery clamp). Cmd over wheel limit: the same on "
            "both, the steps whose commanded (v, ω) asks a wheel beyond its limit (clamped by "
            "the firmware on mujoco). Max |ω|: measured. Gap: mujoco − kinematic, where both runs completed. "
            "`formation_mj.studies.gap` documents every column.", "",
            "Durations [s]: " + ", ".join(f"{name} {d:g}" for name, d in durations) + ".", "",
            markdown_table(rows).rstrip("\n")]
    notes = [f"- `{r['scenario']}` on {r['backend']}: {r['note']}" for r in rows if r["note"]]
    payload = [f"- `{r['scenario']}` on {r['backend']}: payload {r['payload']}"
               for r in rows if r["payload"]]
    if notes or payload:
        text += ["", "Notes:", ""] + payload + notes
    return "\n".join(text) + "\n"


def _csv(rows: Sequence[dict[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else repr(row[k])
                             if isinstance(row.get(k), float) else row[k]) for k in COLUMNS})
    return buffer.getvalue()


def _earlier_table(path: Path) -> bool:
    """``path`` is a folder holding an earlier gap table and nothing else (our own
    abandoned ``.gap.*.partial-PID`` files aside)."""
    if not path.is_dir():
        return False
    names = {e.name for e in path.iterdir() if not (e.name.startswith(".gap.")
                                                   and PARTIAL_TAG in e.name)}
    return bool(names) and names <= set(GAP_FILES)


def check_out_dir(out_dir: str | Path, overwrite: bool = False) -> None:
    """`ConfigError` (field ``--out``) unless ``out_dir`` can take the table: a new or empty
    folder (checked like a run folder, `formation_mj.pipeline.output.RunFolder`), or — with
    ``overwrite`` — one holding an earlier gap table only, which is then replaced. Creates
    nothing."""
    path = Path(os.path.abspath(os.fspath(out_dir)))
    if _earlier_table(path):
        if not overwrite:
            raise ConfigError("--out", f"{out_dir}: holds an earlier gap table; choose another folder or "
                                       f"add --overwrite to replace it")
        if not os.access(path, os.W_OK | os.X_OK):
            raise ConfigError("--out", f"{out_dir}: cannot write there (permission denied)")
        return
    if path.is_dir() and any(path.iterdir()):
        raise ConfigError("--out", f"{out_dir}: is not empty and holds no gap table "
                                   f"({', '.join(GAP_FILES)}); choose a new or empty folder")
    RunFolder(path, field="--out")


def write_gap(rows: Sequence[dict[str, Any]], out_dir: str | Path,
              overwrite: bool = False) -> dict[str, Path]:
    """Write ``gap.csv`` (every column of `COLUMNS`, full precision, None as an empty cell)
    and ``gap.md`` (the Markdown table with units, the durations and the notes) into
    ``out_dir``; returns their paths by name.

    Atomic: a new or empty folder is staged aside and renamed into place whole
    (`RunFolder`); in a folder holding an earlier table each file is written beside its
    target and renamed over it. A crash leaves the earlier files (or none), never a
    truncated one. `ConfigError` (``--out``) for a folder that cannot take it
    (`check_out_dir`).
    """
    if not rows:
        raise ConfigError("rows", "no rows to write")
    contents = {"gap.csv": _csv(rows), "gap.md": _markdown(rows)}
    check_out_dir(out_dir, overwrite)
    path = Path(os.path.abspath(os.fspath(out_dir)))
    try:
        if _earlier_table(path):
            partial = {name: path / f".{name}{PARTIAL_TAG}{os.getpid()}" for name in contents}
            try:
                for name, text in contents.items():
                    with open(partial[name], "w", encoding="utf-8") as f:
                        f.write(text)
                        f.flush()
                        os.fsync(f.fileno())
                for name in contents:
                    os.replace(partial[name], path / name)
            finally:
                for p in partial.values():
                    if p.exists():
                        p.unlink()
        else:
            with RunFolder(path, field="--out") as folder:
                staging = folder.staging
                assert staging is not None  # the folder is open
                for name, text in contents.items():
                    (staging / name).write_text(text, encoding="utf-8")
                folder.commit()
    except OSError as err:
        raise ConfigError("--out", f"{out_dir}: cannot write there "
                                   f"({err.strerror or err})") from None
    return {name: path / name for name in contents}


# --- the command line -------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        self.exit(EXIT_BAD_INPUT, f"error: {self.prog}: {message} (see --help)\n")


def _parser(prog: str = "formation-mj gap") -> argparse.ArgumentParser:
    parser = _Parser(prog=prog,
                     description="Run every shipped scenario (or those named) on the kinematic "
                                 "and the mujoco backend and write DIR/gap.csv and DIR/gap.md.")
    parser.add_argument("scenarios", nargs="*", metavar="SCENARIO",
                        help="scenario files or shipped names (default: all shipped)")
    parser.add_argument("--out", metavar="DIR", required=True,
                        help="output folder: new or empty (or holding an earlier gap table, "
                             "with --overwrite)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an earlier gap table in DIR")
    parser.add_argument("--workers", type=int, default=0, metavar="N",
                        help="worker processes (default 0: run in this process)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="shorten every run to at most S seconds")
    parser.add_argument("--physics-timestep", type=float, default=None, metavar="S",
                        help="the MuJoCo step of the mujoco rows (default: each scenario's own)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m formation_mj.studies.gap``; returns the exit status (0, 2 bad input,
    128 + signal when interrupted: nothing is written then)."""
    args = _parser().parse_args(list(argv) if argv is not None else None)

    def stop(signum, frame):
        raise GapInterrupted(signum)

    previous = signal.signal(signal.SIGTERM, stop)
    start = time.perf_counter()
    try:
        _check_workers(args.workers)
        _check_duration(args.duration)
        _check_timestep(args.physics_timestep)
        check_out_dir(args.out, args.overwrite)
        rows = gap_table(args.scenarios or None, args.duration, args.workers, log=sys.stderr,
                         physics_timestep=args.physics_timestep)
        files = write_gap(rows, args.out, args.overwrite)
    except ConfigError as err:
        print("error: " + " ".join(str(err).splitlines()), file=sys.stderr)
        return EXIT_BAD_INPUT
    except GapInterrupted as err:
        print(f"{err}; nothing written", file=sys.stderr)
        return EXIT_SIGNAL_BASE + err.signum
    except KeyboardInterrupt:
        print("interrupted by SIGINT; nothing written", file=sys.stderr)
        return EXIT_SIGNAL_BASE + signal.SIGINT
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(markdown_table(rows), end="")
    print(f"wrote {', '.join(str(p) for p in files.values())} "
          f"({len(rows)} runs in {time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    # the module under its import name (not this __main__ copy), so that what comes back
    # from the workers (rows, GapInterrupted) is of the classes main() knows
    from formation_mj.studies.gap import main as _main

    raise SystemExit(_main())
