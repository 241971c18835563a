"""The scenario file reference's generated half: the keys the loader accepts, the physical
conditions with their ranges (`Conditions`' one table of ranges), the camera's fields, the
robots and controllers by name, and every shipped scenario with its description. The
hand-written half (an example file, the rules) is docs/scenarios.md, which includes this."""

from __future__ import annotations

import dataclasses
import tomllib

import common


def effects_table() -> list[str]:
    """The one effects schema (`formation_mj.control.effects.EFFECT_FIELDS`), with where each
    field is modelled: scenario runs model all of them, each env the ones its task declares."""
    from formation_mj.control.effects import EFFECT_FIELDS, Effects
    from formation_mj.envs import follow_task, tracking_v0, transport_task

    envs = {"transport_v0": transport_task.EFFECTS, "follow_v0": follow_task.EFFECTS,
            "Tracking-v0": tracking_v0.EFFECTS}
    ideal = Effects()
    lines = ["", "### `[effects]`, and an env's `effects=` keyword", "",
             "The same fields, names and units in a scenario's `[effects]` table and in an env's "
             "`effects={...}` keyword; an env's `randomize` takes ranges over the numeric ones. "
             "A runner refuses a field it does not model (the error names the field and lists "
             "what it models).", "",
             "| field | default | allowed | unit | meaning | scenario runs | "
             + " | ".join(f"`{e}`" for e in envs) + " |",
             "| --- | --- | --- | --- | --- | --- | " + " | ".join("---" for _ in envs) + " |"]
    for name, spec in EFFECT_FIELDS.items():
        allowed = "table" if spec.unit == "table" else \
            f"{'[' if spec.low_inclusive else '('}{spec.low:g}, {spec.high:g}]"
        marks = " | ".join("yes" if name in supported else "—" for supported in envs.values())
        lines.append(f"| `{name}` | `{getattr(ideal, name)!r}` | {allowed} | {spec.unit} | "
                     f"{common.escape_html(spec.meaning)} | yes | {marks} |")
    return lines


def generate() -> list:
    from formation_mj.control.camera import CameraSpec
    from formation_mj.control.controllers import CONTROLLERS
    from formation_mj.control.trajectories import REFERENCE_KINDS
    from formation_mj.physics import conditions as cond
    from formation_mj.physics.robots import ROBOTS
    from formation_mj.physics.world import MAX_COORDINATE, OBSTACLE_KEYS
    from formation_mj.pipeline import scenario as sc
    from formation_mj.resources import shipped_scenarios

    lines = ["### Keys", "",
             "| table | keys | required |", "| --- | --- | --- |",
             f"| top level | {', '.join(f'`{k}`' for k in sc.TOP_LEVEL_KEYS)} | "
             f"{', '.join(f'`{k}`' for k in sc.REQUIRED_KEYS)} |",
             f"| `[[robots]]` (1 to {sc.MAX_ROBOTS}) | {', '.join(f'`{k}`' for k in sc.ROBOT_KEYS)} | all |",
             f"| `[payload]` | {', '.join(f'`{k}`' for k in sc.PAYLOAD_KEYS)} | `size` |",
             f"| `[[obstacles]]` | {', '.join(f'`{k}`' for k in OBSTACLE_KEYS)} | `kind`, `size`, `position` |",
             f"| `[sensors]` | {', '.join(f'`{k}`' for k in sc.SENSOR_KEYS)} | |",
             f"| `[reference]` | `kind` = {', '.join(f'`{k}`' for k in REFERENCE_KINDS)} | |", "",
             f"Limits: names of 1 to {sc.MAX_NAME_LENGTH} characters matching `{sc.NAME_PATTERN.pattern}`; "
             f"`duration` up to {sc.MAX_DURATION:g} s and at most {sc.MAX_CONTROL_STEPS:,} control steps; "
             f"coordinates within ±{MAX_COORDINATE:g} m, angles within ±2π; "
             f"tables and arrays nested at most {sc.MAX_NESTING} deep; files of at most "
             f"{sc.MAX_FILE_BYTES // 1024} KiB.", "",
             "`type` is one of " + ", ".join(f"`{r}`" for r in ROBOTS) + " ([Robots](generated/robots/index.md)); "
             "`[controller] name` one of " + ", ".join(f"`{c}`" for c in CONTROLLERS)
             + " ([Papers](generated/papers/index.md)).", "",
             "### `[conditions]`", "",
             "| field | default | allowed | unit | meaning |", "| --- | --- | --- | --- | --- |"]
    defaults = {f.name: f.default for f in dataclasses.fields(cond.Conditions)}
    for name, (low, high, lo_inc, hi_inc, unit, meaning) in cond.NUMERIC_FIELDS.items():
        allowed = f"{'[' if lo_inc else '('}{low:g}, {high:g}{']' if hi_inc else ')'}"
        lines.append(f"| `{name}` | `{defaults.get(name)!r}` | {allowed} | {unit} | {meaning} |")
    lines.append(f"| `cone` | `{defaults['cone']!r}` | {', '.join(map(repr, cond.CONES))} | | friction cone |")
    lines.append(f"| `speed_loop` | `{defaults['speed_loop']!r}` | {', '.join(map(repr, cond.SPEED_LOOPS))}"
                 " | | where the wheel-speed PI runs: inside MuJoCo's `dcmotor`, or in Python at `speed_loop_rate` |")
    lines += ["", "With `cone = \"pyramidal\"` these ranges are narrower:", "",
              "| field | allowed | why |", "| --- | --- | --- |"]
    for name, (low, high, why) in cond.PYRAMIDAL_RANGES.items():
        lines.append(f"| `{name}` | [{low:g}, {high:g}] | {why} |")
    lines += effects_table()
    lines += ["", "### `[sensors.camera]`", "", "| field | default |", "| --- | --- |"]
    for f in dataclasses.fields(CameraSpec):
        lines.append(f"| `{f.name}` | `{f.default!r}` |")
    lines += ["", common.escape_html(common.textwrap.dedent(CameraSpec.__doc__.split("\n", 1)[1])).strip(), "",
              "### Shipped scenarios", "",
              "Run any of them by name from any folder (`formation-mj run NAME`); the files are in `envs/`.",
              "", "| name | robots | backend | controller | description |", "| --- | --- | --- | --- | --- |"]
    for path in shipped_scenarios():
        data = tomllib.loads(path.read_text())
        robots = data.get("robots", [])
        types = sorted({r.get("type", "?") for r in robots})
        lines.append(f"| `{path.stem}` | {len(robots)} × {', '.join(types)} | {data.get('backend', 'kinematic')} "
                     f"| `{data.get('controller', {}).get('name', '')}` "
                     f"| {common.escape_html(data.get('description', ''))} |")
    lines.append(common.footer("docs/gen/gen_scenarios.py"))
    return [common.write("_snippets/scenario_schema.md", "\n".join(lines))]
