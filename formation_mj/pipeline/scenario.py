"""Scenario files: one TOML file describes one run.

`load_scenario(path)` parses and validates a file strictly — malformed TOML, an unknown key
at any level, a value of the wrong type or out of range, an unknown robot, reference or
controller kind all raise `ConfigError` naming the file and the dotted field (e.g.
``envs/x.toml: conditions.floor_friction: -1 is outside the allowed range (0, 5]``). Nothing
is simulated or written while loading, so a caller can validate fully before it creates any
output.

Refused as well, because a run could not mean what the file says or would never end:
anything but a regular file of at most 1 MiB (a FIFO would block forever), values nested
more than 16 levels (Python's TOML parser recurses), a name that is not a safe folder name,
more than 10 million control steps, a robot placed beyond 10 km of the origin or turned more
than one turn either way, and a robot placed inside an obstacle (both backends). Accepted with
a warning in `Scenario.warnings` (the run shows what happens): robots that start overlapping
on the kinematic backend (its robots are the papers' points; the collision report counts the
overlap) and a payload heavier than its carriers' combined rated payload.

Schema (see the shipped envs/*.toml)::

    name = "s000_ex1_ellipse"     # [A-Za-z0-9_.-], 1-100 characters, not starting with '.':
                                  #   also the default output folder name runs/<name>/
    description = "one line"      # optional
    duration = 200.0              # s, (0, 1e5]
    control_dt = 0.01             # s, the controller step τ, (0, 1]; at most 1e7 steps
    backend = "kinematic"         # optional: kinematic (default) | mujoco
    seed = 0                      # optional integer >= 0

    [[robots]]                    # one table per robot, in order; robot i is "robot_i"
    type = "burger"               # formation_mj.physics.robots.ROBOTS key
    pose = [0.0, 0.0, 0.0]        # x, y [m] in [-1e4, 1e4], θ [rad] in [-2π, 2π]

    [reference]                   # formation_mj.control.trajectories.make_reference
    [formation]                   # optional, formation_mj.control.formation.make_formation
    [controller]                  # formation_mj.control.controllers.make_controller
    [payload]                     # optional: size = [sx, sy, sz] (full sizes, m),
                                  #           carriers = [robot indices] (default: all)
    [conditions]                  # optional, formation_mj.physics.conditions.Conditions fields
    [[obstacles]]                 # optional: kind = box | cylinder | wall | polygon,
                                  #   size = MuJoCo half sizes (box: hx, hy, hz;
                                  #   cylinder: radius, half height; wall: half length,
                                  #   half thickness, half height; polygon: [half height]),
                                  #   vertices = [[x, y], ...] (polygon only: m in its own
                                  #   frame, 3 to 64, a simple polygon, convex or not, either
                                  #   direction, the first not repeated), position = [x, y]
                                  #   (m, as poses), yaw = rad in [-2π, 2π]; no robot may
                                  #   start inside one
    [effects]                     # optional, formation_mj.control.effects.Effects fields
                                  #   (sensor_noise, sensor_dropout, message_delay,
                                  #   message_loss, command_delay, command_loss,
                                  #   controller_rate; [effects.odometry] encoders)
    [sensors.camera]              # optional, formation_mj.control.camera.CameraSpec fields
                                  #   (rho_min, rho_max, alpha_min, alpha_max,
                                  #   obstacle_range, rate, noise_rho, noise_alpha,
                                  #   dropout): the camera of controllers with needs_camera,
                                  #   instead of the one the controller declares
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from formation_mj.control.camera import CameraSpec
from formation_mj.control.effects import Effects
from formation_mj.errors import ConfigError
from formation_mj.maths import whole_multiple
from formation_mj.physics.conditions import Conditions
from formation_mj.physics.footprints import disc_obstacle_gap
from formation_mj.physics.robots import RobotSpec, get_robot
from formation_mj.physics.simulator import BACKENDS
from formation_mj.physics.world import (
    Obstacle,
    PayloadSpec,
    RobotPlacement,
    check_angle,
    check_position,
    obstacles_from_tables,
)
from formation_mj.resources import shipped_scenario, shipped_scenarios
from formation_mj.validation import (
    check_array_of_tables,
    check_choice,
    check_keys,
    check_number,
    check_table,
    check_vector,
    type_name,
)

TOP_LEVEL_KEYS = ("name", "description", "duration", "control_dt", "backend", "seed", "robots",
                  "reference", "formation", "controller", "payload", "conditions", "obstacles",
                  "effects", "sensors")
# [reference] is optional: leader-follower controllers define their leaders themselves.
REQUIRED_KEYS = ("name", "duration", "control_dt", "robots", "controller")
ROBOT_KEYS = ("type", "pose")
PAYLOAD_KEYS = ("size", "carriers")
SENSOR_KEYS = ("camera",)
MAX_ROBOTS = 64
MAX_DURATION = 1.0e5
# The longest run a file may ask for: MAX_DURATION at a 100 Hz control step (the wheel-speed
# loop rate). Far more than any shipped scenario (at most 40,000 steps), and it keeps an
# impossible request (1e5 s at 1 µs: 1e11 steps) from being attempted at all.
MAX_CONTROL_STEPS = 10_000_000
# The name is also the output folder runs/<name>/: letters, digits, '_', '.' and '-' only (no
# path separator), not starting with '.' (no '.', '..' or hidden folder). 100 characters
# leave room under the 255-byte limit of one path component on Linux and macOS for what is
# put beside or around a name (suffixes, prefixes such as ppo_) and keep it readable.
NAME_PATTERN = re.compile(r"[A-Za-z0-9_\-][A-Za-z0-9_.\-]*")  # (fullmatch: "$" would let "abc\n" in)
MAX_NAME_LENGTH = 100
# Scenario values nest at most this deep (the shipped files: 4; a piecewise leader: 6).
# tomllib recurses per level and copy.deepcopy of the tables too, so a deeper file is refused
# before either can exhaust Python's recursion limit.
MAX_NESTING = 16
MAX_FILE_BYTES = 1 << 20  # scenario files are a few kB; this refuses a wrongly chosen file


@dataclass(frozen=True)
class Scenario:
    """A validated scenario.

    ``reference`` and ``formation`` are the built objects (they are stateless); the
    controller keeps memory, so the scenario holds its table and `make_controller` builds a
    fresh one for every run. ``placements`` are in file order: robot i is ``robot_i``.
    """

    name: str
    description: str
    duration: float
    control_dt: float
    backend: str
    seed: int
    placements: tuple[RobotPlacement, ...]
    reference: Any
    formation: Any | None
    controller_table: Mapping[str, Any]
    payload: PayloadSpec | None
    conditions: Conditions
    obstacles: tuple[Obstacle, ...] = ()
    source: Path | None = None
    effects: Effects = Effects()
    # [sensors.camera]: the camera of a controller with needs_camera (None: the controller's own)
    camera: CameraSpec | None = None
    # What the loader accepted but a user should hear about (printed before a run, kept in
    # metrics.json["warnings"]); bad input is refused instead. Each is "<field>: <message>"
    # (the printer adds the file), e.g. "conditions.payload_mass: 80 kg is above ...".
    warnings: tuple[str, ...] = ()
    # the factor s a slowed run was made with (`formation_mj.pipeline.time_scale`); 1: as written
    time_scale: float = 1.0

    @property
    def robots(self) -> list[RobotSpec]:
        return [p.spec for p in self.placements]

    @property
    def n_robots(self) -> int:
        return len(self.placements)

    @property
    def n_steps(self) -> int:
        """Number of control steps: floor(duration / control_dt) (at least 1)."""
        return _control_steps(self.duration, self.control_dt)

    @property
    def source_name(self) -> str:
        return str(self.source) if self.source is not None else "<scenario>"

    def make_controller(self):
        """A fresh controller (no memory of earlier runs) built from the controller table."""
        from formation_mj.control.controllers import make_controller

        try:
            return make_controller(copy.deepcopy(dict(self.controller_table)), self.reference,
                                   self.formation, self.robots, field="controller")
        except ConfigError as err:
            raise _sourced(err, self.source) from None

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed. Backend/control_dt consistency and the robots'
        start are re-checked, and the warnings recomputed (unless ``warnings`` is given)."""
        new = dataclasses.replace(self, **changes)
        new.check_backend(new.backend)
        try:
            _check_start(new.placements, new.obstacles)
        except ConfigError as err:
            raise _sourced(err, new.source) from None
        if "warnings" not in changes:
            new = dataclasses.replace(new, warnings=_warnings(new))
        return new

    def check_backend(self, backend: str) -> None:
        """Raise `ConfigError` (naming the file) if this scenario cannot run on ``backend``.

        mujoco: control_dt must be a whole multiple of the wheel-speed loop period
        (conditions.speed_loop_rate) and robots must not start overlapping.
        """
        try:
            _check_backend(backend, self.control_dt, self.conditions, self.placements)
        except ConfigError as err:
            raise _sourced(err, self.source) from None


def _sourced(err: ConfigError, source: Path | str | None) -> ConfigError:
    if source is None or err.source is not None:
        return err
    return err.with_source(str(source))


# --- small typed readers -------------------------------------------------------------------
def _string(field: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ConfigError(field, f"expected a string, got {type_name(value)} {value!r}")
    return value


def _folder_name(field: str, value: Any) -> str:
    """A name that is safe as one folder name (`NAME_PATTERN`, `MAX_NAME_LENGTH`)."""
    value = _string(field, value)
    if len(value) > MAX_NAME_LENGTH:
        raise ConfigError(field, f"{value[:20]!r}... has {len(value)} characters; at most "
                                 f"{MAX_NAME_LENGTH} allowed (it names the output folder)")
    if not NAME_PATTERN.fullmatch(value):
        raise ConfigError(field, f"{value!r} is not a safe folder name: use 1 to "
                                 f"{MAX_NAME_LENGTH} letters, digits, '_', '.' and '-', not "
                                 "starting with '.' (it names the output folder runs/<name>/)")
    return value


def _control_steps(duration: float, control_dt: float) -> int:
    """floor(duration / control_dt) (at least 1); 1e-9 absorbs 200.0 / 0.01 = 19999.999…"""
    return max(1, int(math.floor(duration / control_dt + 1e-9)))


def _check_control_steps(duration: float, control_dt: float) -> None:
    """At most `MAX_CONTROL_STEPS` steps, i.e. floor(duration / control_dt + 1e-9) <= MAX,
    tested on the float ratio: it may be inf (control_dt = 5e-324), which floor refuses."""
    ratio = duration / control_dt
    if ratio + 1e-9 >= MAX_CONTROL_STEPS + 1:
        raise ConfigError("control_dt", f"{control_dt:g} s over duration = {duration:g} s is "
                                        f"{ratio:.3g} control steps; at most "
                                        f"{MAX_CONTROL_STEPS:,} allowed (e.g. 1e5 s at 0.01 s)")


def _check_nesting(data: Mapping[str, Any]) -> None:
    """`ConfigError` naming the first value nested deeper than `MAX_NESTING` arrays and tables
    (the document itself is level 1). Iterative, so it cannot itself recurse too deep."""
    stack: list[tuple[str, Any, int]] = [("", data, 1)]
    while stack:
        field, value, level = stack.pop()
        if isinstance(value, dict):
            children = [(f"{field}.{k}" if field else str(k), v) for k, v in value.items()]
        elif isinstance(value, list):
            children = [(f"{field}[{i}]", v) for i, v in enumerate(value)]
        else:
            continue
        if level > MAX_NESTING:
            raise ConfigError(field, f"nested more than {MAX_NESTING} arrays or tables deep; "
                                     "scenario values never need that")
        stack.extend((f, v, level + 1) for f, v in reversed(children))


def _integer(field: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(field, f"expected an integer, got {type_name(value)} {value!r}")
    if not low <= value <= high:
        raise ConfigError(field, f"{value} is outside the allowed range [{low}, {high}]")
    return value


# --- sections ------------------------------------------------------------------------------
def _placements(value: Any) -> tuple[RobotPlacement, ...]:
    tables = check_array_of_tables("robots", value)
    if not 1 <= len(tables) <= MAX_ROBOTS:
        raise ConfigError("robots", f"expected 1 to {MAX_ROBOTS} robots, got {len(tables)}")
    placements = []
    for i, table in enumerate(tables):
        field = f"robots[{i}]"
        check_keys(field, table, ROBOT_KEYS)
        for key in ROBOT_KEYS:
            if key not in table:
                raise ConfigError(f"{field}.{key}", "missing required key")
        spec = get_robot(_string(f"{field}.type", table["type"]), field=f"{field}.type")
        x, y, theta = check_vector(f"{field}.pose", table["pose"], 3)
        check_position(f"{field}.pose", (x, y))
        check_angle(f"{field}.pose[2]", theta)
        placements.append(RobotPlacement(spec, x, y, theta))
    return tuple(placements)


def _payload(value: Any, n_robots: int) -> PayloadSpec:
    table = check_table("payload", value)
    check_keys("payload", table, PAYLOAD_KEYS)
    if "size" not in table:
        raise ConfigError("payload.size", "missing required key (full box size [sx, sy, sz] m)")
    sx, sy, sz = check_vector("payload.size", table["size"], 3, 0.0, 10.0, low_inclusive=False)
    size = (sx, sy, sz)
    carriers_raw = table.get("carriers", list(range(n_robots)))
    if not isinstance(carriers_raw, list) or not carriers_raw:
        raise ConfigError("payload.carriers", "expected a non-empty array of robot indices")
    carriers = tuple(_integer(f"payload.carriers[{i}]", c, 0, n_robots - 1)
                     for i, c in enumerate(carriers_raw))
    if len(set(carriers)) != len(carriers):
        raise ConfigError("payload.carriers", f"robot indices must be unique, got {list(carriers)}")
    return PayloadSpec(size=size, carriers=carriers)


def _sensors(value: Any, control_dt: float) -> CameraSpec | None:
    """The ``[sensors]`` table: ``[sensors.camera]`` (`CameraSpec.from_mapping`), whose
    period must be a whole multiple of the control step."""
    table = check_table("sensors", value)
    check_keys("sensors", table, SENSOR_KEYS)
    if "camera" not in table:
        return None
    camera = CameraSpec.from_mapping(check_table("sensors.camera", table["camera"]), "sensors.camera")
    camera.period_steps(control_dt, "sensors.camera")
    return camera


def _check_backend(backend: str, control_dt: float, conditions: Conditions,
                   placements: tuple[RobotPlacement, ...]) -> None:
    check_choice("backend", backend, BACKENDS)
    if backend != "mujoco":
        return
    if conditions.speed_loop == "physics":  # the loop runs every physics step
        whole_multiple("control_dt", control_dt, conditions.physics_timestep, "the physics timestep",
                       context=f"(conditions.physics_timestep = {conditions.physics_timestep:g} s) on "
                               "the mujoco backend")
    else:
        whole_multiple("control_dt", control_dt, conditions.speed_loop_period,
                       "the wheel-speed loop period",
                       context=f"(conditions.speed_loop_rate = {conditions.speed_loop_rate:g} Hz, "
                               "speed_loop = 'discrete') on the mujoco backend")
    pairs = _overlapping_pairs(placements)
    if pairs:
        j, i, gap, need = pairs[0]
        raise ConfigError(
            f"robots[{i}].pose",
            f"robot {i} starts {gap:.3f} m from robot {j}, closer than their body radii "
            f"allow ({need:.3f} m): the bodies would overlap on the mujoco backend")


def _check_start(placements: tuple[RobotPlacement, ...], obstacles: tuple[Obstacle, ...]) -> None:
    """Refuse a robot whose body (a disc of its ``body_radius``) starts overlapping an
    obstacle's footprint: on MuJoCo the contact solver throws it (a carried box rose 0.21 m)
    and the kinematic backend would report a collision from t = 0, neither being the
    experiment the file describes."""
    for i, p in enumerate(placements):
        for k, obstacle in enumerate(obstacles):
            if disc_obstacle_gap(p.x, p.y, p.spec.body_radius, obstacle) < 0.0:
                raise ConfigError(
                    f"robots[{i}].pose",
                    f"robot {i} at ({p.x:g}, {p.y:g}) starts inside obstacles[{k}] (a "
                    f"{obstacle.kind} at ({obstacle.x:g}, {obstacle.y:g})): its body (radius "
                    f"{p.spec.body_radius:g} m) overlaps the obstacle; place it outside")


def _overlapping_pairs(placements: tuple[RobotPlacement, ...]
                       ) -> list[tuple[int, int, float, float]]:
    """(j, i, distance [m], sum of body radii [m]) for every pair j < i whose bodies overlap."""
    pairs = []
    for i, a in enumerate(placements):
        for j in range(i):
            b = placements[j]
            gap = math.hypot(a.x - b.x, a.y - b.y)
            need = a.spec.body_radius + b.spec.body_radius
            if gap < need:
                pairs.append((j, i, gap, need))
    return pairs


def _warnings(scenario: Scenario) -> tuple[str, ...]:
    """What the loader accepts but a user should hear about, each "<field>: <message>"."""
    out = []
    pairs = _overlapping_pairs(scenario.placements)
    if pairs and scenario.backend == "kinematic":  # refused on mujoco (`_check_backend`)
        j, i, gap, need = pairs[0]
        more = f" (and {len(pairs) - 1} more pair(s))" if len(pairs) > 1 else ""
        out.append(f"robots[{i}].pose: robot {i} starts {gap:.3f} m from robot {j}, closer than "
                   f"their body radii allow ({need:.3f} m){more}: the kinematic backend runs "
                   "them as points and the collision report will count the overlap")
    if scenario.payload is not None:
        carriers = [scenario.placements[c].spec for c in scenario.payload.carriers]
        rated = sum(spec.payload_max for spec in carriers)
        mass = scenario.conditions.payload_mass
        if mass > rated:
            kinds = ", ".join(f"{carriers.count(spec)} x {spec.name} {spec.payload_max:g} kg"
                              for spec in dict.fromkeys(carriers))
            out.append(f"conditions.payload_mass: {mass:g} kg is above the carriers' combined "
                       f"rated payload of {rated:g} kg ({kinds}): the robots carry more than "
                       "their specification allows")
    return tuple(out)


def scenario_from_dict(data: Mapping[str, Any], source: Path | str | None = None) -> Scenario:
    """Validate a parsed scenario table (as from ``tomllib``) and build the `Scenario`."""
    src = Path(source) if source is not None else None
    try:
        _check_nesting(data)
        return _build(dict(data), src)
    except ConfigError as err:
        raise _sourced(err, src) from None


def _factory(where: str, fn, *args, **kwargs):
    """Call another module's factory; stray exceptions become `ConfigError` on ``field``."""
    try:
        return fn(*args, **kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError, KeyError, IndexError) as err:
        raise ConfigError(where, f"invalid table: {err}") from None


def _build(data: dict, source: Path | None) -> Scenario:
    check_keys("", data, TOP_LEVEL_KEYS)
    for key in REQUIRED_KEYS:
        if key not in data:
            raise ConfigError(key, "missing required key")

    name = _folder_name("name", data["name"])
    description = _string("description", data.get("description", ""))
    duration = check_number("duration", data["duration"], 0.0, MAX_DURATION, low_inclusive=False)
    control_dt = check_number("control_dt", data["control_dt"], 0.0, 1.0, low_inclusive=False)
    if control_dt > duration:
        raise ConfigError("control_dt", f"{control_dt:g} s is longer than duration = {duration:g} s")
    _check_control_steps(duration, control_dt)
    backend = check_choice("backend", data.get("backend", "kinematic"), BACKENDS)
    seed = _integer("seed", data.get("seed", 0), 0, 2**32 - 1)
    placements = _placements(data["robots"])
    robots = [p.spec for p in placements]

    conditions_table = check_table("conditions", data.get("conditions", {}))
    conditions = _factory("conditions", Conditions.from_mapping, conditions_table, field="conditions")

    payload = _payload(data["payload"], len(placements)) if "payload" in data else None
    obstacles = obstacles_from_tables(data["obstacles"]) if "obstacles" in data else ()
    _check_start(placements, obstacles)

    from formation_mj.control.controllers import make_controller
    from formation_mj.control.formation import make_formation
    from formation_mj.control.trajectories import make_reference

    reference = None
    if "reference" in data:
        reference_table = check_table("reference", data["reference"])
        reference = _factory("reference", make_reference, copy.deepcopy(reference_table),
                             field="reference")
    effects = _factory("effects", Effects.from_mapping, check_table("effects", data.get("effects", {})))
    camera = _sensors(data["sensors"], control_dt) if "sensors" in data else None
    formation = None
    if "formation" in data:
        formation_table = check_table("formation", data["formation"])
        formation = _factory("formation", make_formation, copy.deepcopy(formation_table),
                             len(placements), field="formation")
    controller_table = check_table("controller", data["controller"])
    # Build once now so that unknown names, keys and gains fail at load time.
    _factory("controller", make_controller, copy.deepcopy(controller_table), reference, formation,
             robots, field="controller")

    _check_backend(backend, control_dt, conditions, placements)
    _factory("effects", effects.delay_updates, control_dt)  # rates fit the control step
    _factory("effects", effects.steps, "command_delay", control_dt, "control_dt =")
    scenario = Scenario(name=name, description=description, duration=duration,
                        control_dt=control_dt, backend=backend, seed=seed, placements=placements,
                        reference=reference, formation=formation,
                        controller_table=copy.deepcopy(controller_table), payload=payload,
                        conditions=conditions, obstacles=obstacles, source=source, effects=effects,
                        camera=camera)
    return dataclasses.replace(scenario, warnings=_warnings(scenario))


_TOML_POSITION = re.compile(r"\s*\(at line (\d+), column (\d+)\)\s*$")


def resolve_scenario(path: str | Path) -> Path:
    """The scenario file ``path`` names: an existing path, else a shipped scenario of that name
    (``transport_pentagon`` or ``transport_pentagon.toml``, `formation_mj.resources`).
    `ConfigError` if neither exists, or if the path is not a regular file (a FIFO or a device
    would block or never end)."""
    path = Path(path)
    if not path.exists():
        shipped = shipped_scenario(str(path))
        if shipped is None:
            names = ", ".join(p.stem for p in shipped_scenarios())
            raise ConfigError("file", f"no such scenario file, and no shipped scenario of that name "
                                      f"(shipped: {names})", source=str(path))
        return shipped
    if path.is_dir():
        raise ConfigError("file", "is a directory, expected a .toml scenario file", source=str(path))
    if not path.is_file():
        raise ConfigError("file", "is not a regular file (a pipe, socket or device); expected a "
                                  ".toml scenario file", source=str(path))
    return path


def load_scenario(path: str | Path) -> Scenario:
    """Read, parse and validate a scenario file (or a shipped scenario by name, see
    `resolve_scenario`); `ConfigError` naming file and field if bad."""
    path = resolve_scenario(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError("file", f"{size:,} bytes is larger than a scenario file may be "
                                      f"({MAX_FILE_BYTES:,} bytes)", source=str(path))
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError("file", "no such scenario file", source=str(path)) from None
    except IsADirectoryError:
        raise ConfigError("file", "is a directory, expected a .toml scenario file",
                          source=str(path)) from None
    except OSError as err:
        raise ConfigError("file", f"cannot read: {err.strerror or err}", source=str(path)) from None
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark (Windows editors write one) is fine
    except UnicodeDecodeError as err:
        raise ConfigError("file", f"not UTF-8 text ({err.reason} at byte {err.start})",
                          source=str(path)) from None
    try:
        data = tomllib.loads(text)
    except RecursionError:  # tomllib recurses once per nested array or inline table
        raise ConfigError("toml", f"nested too deeply to parse; scenario values nest at most "
                                  f"{MAX_NESTING} arrays or tables deep",
                          source=str(path)) from None
    except tomllib.TOMLDecodeError as err:
        message = str(err)
        where = _TOML_POSITION.search(message)
        field = "toml"
        if where:
            field = f"line {where.group(1)}, column {where.group(2)}"
            message = message[: where.start()]
        raise ConfigError(field, f"malformed TOML: {message}", source=str(path)) from None
    return scenario_from_dict(data, source=path)
