"""The controller interface every formation controller shares.

A controller is built from its scenario parameters, ``reset`` once per run with the
number of robots and its control step, then called once per control step with what it
may observe. It keeps its own memory (e.g. the previous θ_d of seed 000 (6)) and returns
the unicycle command it wants, before any saturation by the robot.

Each controller class declares its numeric parameters once, as a frozen dataclass
(`ControllerParams` subclass, its ``params_type``) whose fields are made by `param`: each
field a float with its default, and in its metadata the `Param` (unit, meaning, allowed
range, search range). The controller holds its values as ``self.p`` (typed: ``self.p.eta_v``);
``PARAMS`` (name → `Param`) is derived from the fields. The base class reads them from a
scenario's ``[controller]`` table (`Controller.from_table`), fills the defaults of direct
construction (`Controller.set_params`) and reports them (`Controller.params`), so a default
or a range is written in one place only.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, ClassVar, Self

import numpy as np

from formation_mj.control.leaders import make_leader
from formation_mj.errors import ConfigError
from formation_mj.validation import check_keys, check_number


@dataclass
class Observation:
    """What a controller sees at time ``t`` [s].

    Attributes:
        t: time [s].
        poses: [N, 3] (x, y, θ) each robot measures of itself — truth, or its odometry
            (seed 001 (2.1)-(2.2)) when the scenario's ``[effects.encoders]`` is on.
        velocities: [N, 2] measured (v, ω) of every robot.
        extras: ``received`` [N, N, 5] (row i: what robot i knows of every robot, from
            messages), ``fresh`` [N, N] bool (a message from j reached i at this update), and
            ``ranges`` [N, 3] (front, left, right) [m] for controllers with ``needs_ranges``,
            and ``camera`` (a dict of [N] arrays, `formation_mj.control.camera`) for
            controllers with ``needs_camera``.
    """

    t: float
    poses: np.ndarray
    velocities: np.ndarray
    extras: dict[str, Any] = field(default_factory=dict)

    def known(self, i: int, j: int) -> np.ndarray:
        """(x, y, θ, v, ω) of robot ``j`` as robot ``i`` knows it: from the last message of j
        that reached i (``extras["received"]``, with the real-robot channel of seed 001), else
        robot j's measured state now."""
        received = self.extras.get("received")
        if received is not None:
            return received[i, j]
        return np.concatenate([self.poses[j], self.velocities[j]])


@dataclass
class ControlOutput:
    """What a controller returns.

    Attributes:
        cmd: [N, 2] (v [m/s], ω [rad/s]) wanted by the controller (before saturation).
        target: [N, 2] each robot's desired position (x, y) at this step [m].
        info: named per-robot diagnostics, each an array of length N (e.g. ``e_theta``).
    """

    cmd: np.ndarray
    target: np.ndarray
    info: dict[str, np.ndarray] = field(default_factory=dict)


# No controller parameter here is meaningful beyond this magnitude (the largest default is 120):
# a bound for the ranges that are open above.
PARAM_MAGNITUDE = 1e6


@dataclass(frozen=True)
class Param:
    """One numeric parameter of a controller.

    Attributes:
        default: the value when a table or a constructor call leaves it out.
        unit: its unit (``"1/s"``, ``"m"``, ``"-"``).
        meaning: what it is, with the equation it enters (e.g. ``seed 000 (7)``).
        low, high: the allowed range; ``low_inclusive``, ``high_inclusive`` close its ends.
            The default range (0, inf] is that of a gain.
        search: (low, high), the finite range ``formation-mj tune`` searches (log-uniform,
            inside the allowed range); None: the parameter is not tuned.
    """

    default: float
    unit: str
    meaning: str
    low: float = 0.0
    high: float = math.inf
    low_inclusive: bool = False
    high_inclusive: bool = True
    search: tuple[float, float] | None = None

    def read(self, field: str, value: Any) -> float:
        """``value`` as a float inside the range, and no larger in magnitude than
        `PARAM_MAGNITUDE` (an open range is no licence for 1e308, which overflows in the law
        and would surface as a physics divergence); `ConfigError` naming ``field`` if not."""
        value = check_number(field, value, self.low, self.high, self.low_inclusive, self.high_inclusive)
        if abs(value) > PARAM_MAGNITUDE and not (abs(self.low) > PARAM_MAGNITUDE or abs(self.high) < math.inf
                                                 and abs(self.high) > PARAM_MAGNITUDE):
            raise ConfigError(field, f"{value:g} {self.unit} is far outside any value this parameter takes "
                                     f"(|value| <= {PARAM_MAGNITUDE:g}; {self.meaning})")
        return value


# What a controller brings to a task of the testbed's environments. The environments and the
# policies read these from the controller registry (`formation_mj.control.controllers`), so a
# controller's set-up for a task is declared once, in its own module.
FollowPart = tuple["Controller", tuple[int, ...], dict[int, int]]
# A table's ``leader`` key for a controller that acts in follow_v0: the env drives its leader
# robot (robot 0) itself, the controller's row for it is discarded.
IDLE_LEADER = {"kind": "line", "v": 0.1}


@dataclass(frozen=True)
class FollowSetup:
    """How a leader–follower controller acts for ``follow_v0``'s followers.

    Attributes:
        family: the follow_v0 formation family its law is written in
            (`formation_mj.control.follow_formations.FAMILIES`).
        keywords: () -> the follow_v0 keywords that set the task up in the controller's own
            terms (``follow_v0.parallel_env(controller=name)``: its paper's robots, leader,
            formation and control step).
        parts: (env, params, field) -> the (controller, robots, commands) parts that act for
            the followers of ``env`` (a follow_v0 env, read for its ``formation``, ``robot``,
            ``params`` and leader ``motion``): each controller built for the robots ``robots``
            (indices into the env's N + 1 robots, robot 0 the leader), ``commands`` mapping a
            follower robot to its row of that controller's output. ``params`` override the
            defaults; `ConfigError` naming ``field`` on a set-up it cannot act in.
        summary: one line for the policies' documentation.
        on_observations: its law reads only a follower's own pose and what it knows of its
            predecessor (`Observation.known`), so it can act on each follower's own
            observation (``observe = "observations"``).
        source: the shipped scenario file ``keywords`` reads, where it reads one (the
            documentation names the file instead of listing what it holds).
    """

    family: str
    keywords: Callable[[], dict[str, Any]]
    parts: Callable[[Any, dict[str, Any], str], list[FollowPart]]
    summary: str
    on_observations: bool = False
    source: str | None = None


@dataclass(frozen=True)
class TransportSetup:
    """What a controller brings to ``transport_v0``'s robots (and Tracking-v0's robot), which
    it drives around the env's virtual leader on the reference.

    Attributes:
        default_gains: robot spec -> its parameters for that robot when the caller gives none
            (None: the caller must give them).
    """

    default_gains: Callable[[Any], dict[str, float]] | None = None


# the key of a `param` field's metadata that holds its `Param`
PARAM_METADATA = "formation_mj.param"


def param(default: float, unit: str, meaning: str, *, low: float = 0.0, high: float = math.inf,
          low_inclusive: bool = False, high_inclusive: bool = True,
          search: tuple[float, float] | None = None) -> float:
    """A field of a `ControllerParams` dataclass: a float defaulting to ``default``, with its
    `Param` (same arguments: unit, meaning, range, search range) in the field's metadata.
    Typed as the float it holds, as `dataclasses.field` is."""
    spec = Param(default, unit, meaning, low, high, low_inclusive, high_inclusive, search)
    return field(default=default, metadata={PARAM_METADATA: spec})


@dataclass(frozen=True, kw_only=True)
class ControllerParams:
    """Base of a controller's parameters: a frozen dataclass whose every field is a float made
    by `param` (``eta_v: float = param(10.0, "1/m", "distance gain, seed 000 (7)")``).
    A subclass is decorated ``@dataclass(frozen=True, kw_only=True)`` too; it may extend
    another controller's parameters by inheriting from them (fields in declaration order,
    the parent's first)."""

    @classmethod
    def specs(cls) -> dict[str, Param]:
        """name → `Param` of every field, in declaration order; `TypeError` for a field not
        made by `param`."""
        out = {}
        for f in fields(cls):
            spec = f.metadata.get(PARAM_METADATA)
            if not isinstance(spec, Param):
                raise TypeError(f"{cls.__name__}.{f.name} is not declared with param(...)")
            out[f.name] = spec
        return out

    def values(self) -> dict[str, float]:
        """name → value of every field, in declaration order."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


class Controller(ABC):
    """Base class. Subclasses set ``name``, ``equations`` and ``params_type`` (their
    `ControllerParams` dataclass, from which ``PARAMS`` is derived; annotate ``p`` with it)
    plus ``TABLE_KEYS``, the other keys their table may hold, and implement ``build``,
    ``reset`` and ``compute``."""

    name: ClassVar[str]
    equations: ClassVar[str] = ""
    needs_ranges: ClassVar[bool] = False  # the runner then passes extras["ranges"]
    # the runner then passes extras["camera"] (formation_mj.control.camera): the scenario's
    # [sensors.camera], else camera_spec(), each robot watching leaders_of(i)[0]
    needs_camera: ClassVar[bool] = False
    params_type: ClassVar[type[ControllerParams]] = ControllerParams
    # name → `Param`, derived from ``params_type``'s fields when the subclass is made
    PARAMS: ClassVar[Mapping[str, Param]] = MappingProxyType({})
    TABLE_KEYS: ClassVar[tuple[str, ...]] = ()  # non-numeric keys, read by `build`
    # its set-up for the environments' tasks: ``follow`` None where it does not act in
    # follow_v0; ``transport`` None where transport_v0 and Tracking-v0 need its parameters given
    follow: ClassVar[FollowSetup | None] = None
    transport: ClassVar[TransportSetup | None] = None


    p: ControllerParams  # the parameters' values, set by `set_params`

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "PARAMS" in cls.__dict__:
            raise TypeError(f"{cls.__name__}: declare the parameters as a ControllerParams "
                            "dataclass in params_type; PARAMS is derived from it")
        cls.PARAMS = MappingProxyType(cls.params_type.specs())

    def leaders_of(self, i: int) -> tuple[int, ...]:
        """The robots whose messages robot ``i`` needs. When one of them is lost, the runner
        skips robot i's update and holds its previous command (seed 001 sec. 4.2.2)."""
        return ()

    def camera_spec(self):
        """The camera (`formation_mj.control.camera.CameraSpec`) this controller was designed
        for, used when the scenario has no ``[sensors.camera]``; None for a controller
        without ``needs_camera``."""
        return None

    @classmethod
    def from_table(cls, table: Mapping[str, Any], reference, formation, robots,
                   field: str = "controller") -> Self:
        """Build from a scenario's ``[controller]`` table (``name`` plus parameters, strict
        keys: an unknown or out-of-range parameter raises `ConfigError` naming
        ``<field>.<key>``), the reference trajectory, the formation (or None) and the robots'
        specs. Checks the keys, reads every ``PARAMS`` entry (its default where the table
        leaves it out), then hands the rest to `build`."""
        table = dict(table)
        check_keys(field, table, ("name", *cls.PARAMS, *cls.TABLE_KEYS))
        params = {key: spec.read(f"{field}.{key}", table.get(key, spec.default))
                  for key, spec in cls.PARAMS.items()}
        return cls.build(table, params, reference, formation, list(robots), field)

    @classmethod
    @abstractmethod
    def build(cls, table: dict, params: dict[str, float], reference, formation, robots: list,
              field: str) -> Self:
        """The controller from its checked ``params`` and the table's ``TABLE_KEYS``
        (validated here, `ConfigError` naming ``<field>.<key>``)."""

    def set_params(self, params: Mapping[str, float]) -> None:
        """Set ``self.p``, a ``params_type`` with every parameter: the given value (as a
        float), else its default. `TypeError` for a name that is not a parameter (a typo must
        fail loudly)."""
        unknown = sorted(set(params) - set(self.PARAMS))
        if unknown:
            raise TypeError(f"{type(self).__name__} has no parameter(s) {unknown}; "
                            f"parameters: {', '.join(self.PARAMS)}")
        self.p = self.params_type(**{key: float(params.get(key, spec.default))
                                     for key, spec in self.PARAMS.items()})

    def params(self) -> dict[str, float]:
        """The numeric parameters, name → value."""
        return self.p.values()

    @abstractmethod
    def reset(self, n_robots: int, dt: float, observation: Observation) -> None:
        """Forget all memory; called before the first ``compute`` of a run."""

    @abstractmethod
    def compute(self, observation: Observation) -> ControlOutput:
        """One control step."""

    def feasibility(self):
        """The paper's theorem conditions for this controller's parameters, as a
        `formation_mj.control.feasibility.FeasibilityReport`, or None if it has none."""
        return None


def checked_poses(observation: Observation, n_robots: int | None) -> np.ndarray:
    """``observation.poses`` as a float array [n_robots, 3]; raises if the controller was not
    reset (``n_robots`` None) or the shape is wrong."""
    if n_robots is None:
        raise RuntimeError("call reset() before compute()")
    poses = np.asarray(observation.poses, dtype=float)
    if poses.shape != (n_robots, 3):
        raise ValueError(f"observation.poses must have shape ({n_robots}, 3), got {poses.shape}")
    return poses


class LeaderRobots(Controller):
    """Base of the leader–follower controllers of seed 001 §4.2-4.3: the leader robots in
    ``self.motions`` ({robot index: `formation_mj.control.leaders.LeaderMotion`}) drive their
    reference inputs (v_r(t), ω_r(t)) open loop, as in the paper's simulations; a subclass
    sets ``motions`` in its constructor and computes the followers' rows."""

    motions: dict
    _n: int | None  # the number of robots, once reset
    _pose0: np.ndarray | None  # their initial poses, once reset with an observation

    def _reset_leaders(self, n_robots: int, observation: Observation | None) -> None:
        """Remember the number of robots and their initial poses, from which the leaders'
        targets are their exact motions (without an observation: where they are)."""
        self._n = int(n_robots)
        self._pose0 = (None if observation is None
                       else np.asarray(observation.poses, dtype=float).copy())

    def _leader_rows(self, t: float, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cmd [N, 2], target [N, 2]) at ``t`` [s] with the leader robots' rows filled —
        cmd (v_r(t) [m/s], ω_r(t) [rad/s]), target their exact position [m] — and every
        other row cmd 0, target where the robot is."""
        cmd = np.zeros((len(poses), 2))  # poses: [N, 3], from checked_poses
        target = poses[:, :2].copy()
        for r, motion in self.motions.items():
            cmd[r] = motion.command(t)
            if self._pose0 is not None:
                target[r] = motion.pose(t, self._pose0[r])[:2]
        return cmd, target


# --- controller-table helpers shared by the leader-follower controllers --------------------
def robot_index(field: str, value: Any, n: int) -> int:
    """A 0-based robot index in [0, n)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(field, f"expected a robot index (integer), got {value!r}")
    if not 0 <= value < n:
        raise ConfigError(field, f"robot index {value} is outside [0, {n - 1}]")
    return value


def follower_pair(where: str, table: Mapping[str, Any], keys: Sequence[str], n: int,
                  follows: Mapping[int, int]) -> tuple[int, int]:
    """(follower, leader) robot indices of one ``pairs``/``followers`` entry ``table`` at
    ``where``: its required ``keys`` present (``follower``, ``leader`` among them), both
    indices in [0, n), a robot not following itself nor a second robot (``follows``: the
    entries read so far); `ConfigError` naming the key otherwise."""
    for key in keys:
        if key not in table:
            raise ConfigError(f"{where}.{key}", "missing required key")
    f = robot_index(f"{where}.follower", table["follower"], n)
    j = robot_index(f"{where}.leader", table["leader"], n)
    if f == j:
        raise ConfigError(f"{where}.leader", f"robot {f} cannot follow itself")
    if f in follows:
        raise ConfigError(f"{where}.follower", f"robot {f} already follows robot "
                                               f"{follows[f]} (one leader per follower)")
    return f, j


def check_chains(field: str, follows: Mapping[int, int]) -> None:
    """Every follower's chain (``follows``: follower → the robot it follows) must end at a
    leader robot: `ConfigError` on ``field`` for a cycle."""
    for f in follows:
        seen, r = {f}, follows[f]
        while r in follows:
            if r in seen:
                raise ConfigError(field, f"the leader chain of robot {f} is a cycle")
            seen.add(r)
            r = follows[r]


def leader_motions(table: Mapping[str, Any], field: str, roots: Sequence[int],
                   smooth: bool = False) -> dict:
    """The motion of every leader robot in ``roots``: ``table["leader"]`` is one table (the
    same inputs for all) or an array of tables, one per leader robot in index order
    (`formation_mj.control.leaders.make_leader`; ``smooth`` also admits its smooth kinds
    such as ``sine_turn``). No roots: no motions."""
    if not roots:
        return {}
    if "leader" not in table:
        raise ConfigError(f"{field}.leader", "missing required key: the leader robots' motion, "
                                             "e.g. {kind = \"unicycle\", v = 0.1, omega = 0.1}")
    raw = table["leader"]
    if isinstance(raw, list):
        if len(raw) != len(roots):
            raise ConfigError(f"{field}.leader", f"expected {len(roots)} tables (one per leader "
                                                 f"robot {list(roots)}), got {len(raw)}")
        return {r: make_leader(t, f"{field}.leader[{k}]", smooth=smooth).motion
                for k, (r, t) in enumerate(zip(roots, raw))}
    motion = make_leader(raw, f"{field}.leader", smooth=smooth).motion
    return {r: motion for r in roots}

