"""Seed 004 Studies A-C on MuJoCo contact physics, slowed so that TurtleBot3s can drive them.

The thesis's speeds (ū_F up to 1.3 m/s) are beyond TurtleBot3s (Burger: 0.197 m/s at the
11.1 V battery, Waffle Pi: 0.242 m/s; assets/burger/README.md, assets/waffle_pi/README.md).
`formation_mj.pipeline.time_scale` slows a scenario by s ∈ (0, 1] (every speed and rate × s,
every duration ÷ s, the same paths; its docstring checks that s004_fov's law and every
condition of its report are invariant). `FACTORS` are the factors chosen for MuJoCo:

- the largest round s (two decimals) with every speed bound (ū_F, ū_L, u_avoid, u_follow,
  the leader's v) × s ≤ 0.18 m/s and, for the fastest bound at full turn,
  (ū_F + ω̄_F L/2) s ≤ 0.9 × the robot's top wheel speed r ω₀ (L the wheel separation; so
  that a follower turning at ū_F does not saturate a wheel):
  Study A (Burgers, ū_F = 0.8, ω̄_F = 2): s = 0.18 (ū_F s = 0.144 m/s, ω̄_F s = 0.36 rad/s,
  0.173 ≤ 0.177 m/s); Study B (Waffle Pis, ū_F2 = 1.3): s = 0.13 (0.169 m/s, 0.26 rad/s,
  0.206 ≤ 0.218 m/s); Study C (Burgers, ū_F = 1): s = 0.15 (0.15 m/s, 0.3 rad/s, 0.174 ≤
  0.177 m/s). The slowed runs last 1667 s, 528 s and 216 s.

What the runs show (measured on the shared 2-core machine, seed 0; the assertions keep a
margin; times in the slowed clock, "orig." = × s, the thesis's clock):

- the slowed kinematic runs trace the original paths: Study A within 0.062 m (RMS 0.007 m),
  Study C within 0.084 m (RMS 0.03 m), Study B within 0.19 / 0.17 / 0.32 m for L / F1 / F2
  (RMS 0.10 / 0.07 / 0.07 m: the original's 0.05 s step at F2's 1.14 m/s is 5.7 cm, and the
  snake amplifies it), with the same leader losses and regains (A: 2 and 2, within 0.5 s ×
  1/s; B: F1 1 and 1, F2 5 and 5, within 1.4 s orig.; C: 1 and none);
- on MuJoCo (the robots' motors, the castors, the floor contacts), see each study's test.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from formation_mj.cli import main
from formation_mj.control.controllers.s004_fov import STOPPED, TRACKING, FOVFollower
from formation_mj.errors import ConfigError
from formation_mj.physics.robots import ROBOTS
from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import load_scenario
from formation_mj.pipeline.time_scale import (
    check_factor,
    load_time_scaled,
    param_multiplier,
    scale_controller,
    scale_leader,
    time_exponent,
    time_scale_dict,
)

ENVS = Path(__file__).resolve().parent.parent / "envs"
# the time-scale factor per study for MuJoCo (module docstring: why these)
FACTORS = {"a": 0.18, "b": 0.13, "c": 0.15}
SPEED_CAP = 0.18      # m/s: every speed bound x s at most this
WHEEL_MARGIN = 0.9    # (u_F_bar + omega_F_bar L/2) s <= this x r omega_0
SPEED_KEYS = ("u_F_bar", "u_L_bar", "u_avoid", "u_follow")
_CACHE: dict = {}


def _path(study: str) -> Path:
    return ENVS / f"s004_study_{study}.toml"


def _raw(study: str) -> dict:
    import tomllib

    return tomllib.loads(_path(study).read_text())


def _runs(study: str) -> dict:
    """The original kinematic run, and the slowed one on the kinematic and MuJoCo backends."""
    if study not in _CACHE:
        s = FACTORS[study]
        out = {"orig": run(load_scenario(_path(study)), progress=False, verbose=False)}
        for backend in ("kinematic", "mujoco"):
            out[backend] = run(load_time_scaled(_path(study), s), backend=backend,
                               progress=False, verbose=False)
        for r in out.values():
            assert r.ok
        _CACHE[study] = out
    return _CACHE[study]


def _events(rec, f: int) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] at which follower f lost (visible 1 -> 0) and regained (0 -> 1) its leader."""
    v, t = rec["info_visible"][:, f], rec["t"]
    d = np.diff(v)
    return t[1:][d < 0], t[1:][d > 0]


def _true_rho(rec, f: int, j: int) -> np.ndarray:
    """ρ [m] of robot j from robot f, from the true poses (seed 004 (2.5))."""
    P = rec["pose"]
    return np.hypot(*(P[:, j, :2] - P[:, f, :2]).T)


def _clearance(result, i: int) -> float:
    """min over the run of (distance [m] from robot i's centre to the nearest obstacle outline
    − its body radius): ≤ 0 means the disc of the body radius reached an obstacle (the
    chassis is not a disc: MuJoCo's contacts decide collisions)."""
    pts = result.records["pose"][:, i, :2]
    best = np.full(len(pts), np.inf)
    for o in result.scenario.obstacles:
        a = o.outline()
        b = np.roll(a, -1, axis=0)
        ab = b - a
        ap = pts[:, None, :] - a[None]
        u = np.clip(np.sum(ap * ab, axis=2) / np.sum(ab * ab, axis=1), 0.0, 1.0)
        near = a[None] + u[..., None] * ab[None]
        best = np.minimum(best, np.min(np.hypot(*(pts[:, None, :] - near).transpose(2, 0, 1)),
                                       axis=1))
    return float(best.min() - result.scenario.robots[i].body_radius)


def _path_deviation(orig, slowed, s: float) -> np.ndarray:
    """Per robot, max over the original's samples t of |p_orig(t) − p_slowed(t/s)| [m]
    (the slowed positions interpolated linearly between its finer samples)."""
    to, Po = orig.records["t"], orig.records["pose"]
    tk, Pk = slowed.records["t"], slowed.records["pose"]
    dev = []
    for i in range(Po.shape[1]):
        x = np.interp(to / s, tk, Pk[:, i, 0])
        y = np.interp(to / s, tk, Pk[:, i, 1])
        dev.append(np.max(np.hypot(x - Po[:, i, 0], y - Po[:, i, 1])))
    return np.array(dev)


def _moving_slip(rec, floor: float = 0.01) -> np.ndarray:
    """|slip| of the wheels while the wheel rim moves faster than ``floor`` [m/s] (below
    that the ratio (r ω_w − v_w)/max(...) is a quotient of two small numbers)."""
    rim = np.abs(rec["wheel_speed"]) * 0.033
    return np.abs(rec["slip"][rim > floor])


# --- the scaling itself -------------------------------------------------------------------------

def test_units_to_time_exponents():
    cases = {"m/s": -1, "rad/s": -1, "1/s": -1, "m^2/s": -1, "rad^2/s": -1, "m rad/s": -1,
             "rad/(m s)": -1, "s": 1, "m": 0, "rad": 0, "-": 0, "rad/m": 0, "1/m": 0,
             "1/rad": 0, "Hz": -1, "m/s^2": -2}
    assert {u: time_exponent(u) for u in cases} == cases
    assert param_multiplier("m/s", 0.5) == 0.5 and param_multiplier("s", 0.5) == 2.0
    assert param_multiplier("m", 0.5) == 1.0
    for bad in ("furlong/fortnight", "m/s/s", "m/", "", None, "rad/(m h)"):
        if bad == "":
            continue  # "" is dimensionless, like "-"
        with pytest.raises(ConfigError, match="unit"):
            time_exponent(bad, "controller.x (unit)")
    # every unit of every controller is classified
    from formation_mj.control.controllers import CONTROLLERS

    for name, cls in CONTROLLERS.items():
        for key, p in cls.PARAMS.items():
            time_exponent(p.unit, f"{name}.{key}")


def test_bad_factors_are_refused():
    for bad in (0, 0.0, -0.2, 1.0001, 2, float("nan"), float("inf"), "x", True, None, [0.5]):
        with pytest.raises(ConfigError, match="time_scale"):
            check_factor(bad)
        with pytest.raises(ConfigError):
            time_scale_dict(_raw("c"), bad)
    assert check_factor("0.5") == 0.5 and check_factor(1) == 1.0


def test_study_b_dict_scaled_by_unit_with_followers_and_leader_segments():
    s = 0.25
    raw = _raw("b")
    before = copy.deepcopy(raw)
    out = time_scale_dict(raw, s)
    assert raw == before                                   # the input is not changed
    assert out["duration"] == pytest.approx(68.599 / s) and out["control_dt"] == 0.05
    c, c0 = out["controller"], raw["controller"]
    for key, p in FOVFollower.PARAMS.items():
        e = time_exponent(p.unit)
        want = c0.get(key, p.default) * s ** (-e)
        if key in c0 or e != 0:                          # left-out time parameters filled in
            assert c[key] == pytest.approx(want), key
    assert c["rho_min"] == 0.6 and c["alpha_max"] == 0.785398 and c["beta_rho"] == 10.0
    assert c["u_F_bar"] == pytest.approx(0.2) and c["k_rho"] == pytest.approx(0.0053 * s)
    assert c["obstacle_memory"] == pytest.approx(40.0)   # s: / s
    f2 = c["followers"][1]                                # the per-follower table of F2
    assert (f2["follower"], f2["leader"]) == (2, 1)
    assert f2["u_F_bar"] == pytest.approx(1.3 * s) and f2["u_L_bar"] == pytest.approx(0.8 * s)
    assert f2["k_rho"] == pytest.approx(0.0024 * s) and f2["k_alpha_o"] == pytest.approx(s)
    assert c["followers"][0] == {"follower": 1, "leader": 0}
    seg = np.array(c["leader"]["segments"])
    seg0 = np.array(c0["leader"]["segments"])
    np.testing.assert_allclose(seg, seg0 * [1 / s, s, s])
    # the slowed scenario validates and its leader drives the same path, s times slower
    slowed = load_time_scaled(_path("b"), s)
    m0 = load_scenario(_path("b")).make_controller().motions[0]
    m1 = slowed.make_controller().motions[0]
    for t in (5.0, 20.0, 40.0, 68.0):
        np.testing.assert_allclose(m1.pose(t / s, [4, 0.8, 0]), m0.pose(t, [4, 0.8, 0]),
                                   atol=1e-9)
    assert "slowed by time scale s = 0.25" in slowed.description
    assert slowed.warnings[0].startswith("time scale s = 0.25")


def test_leader_kinds_effects_and_sensors():
    s = 0.5
    assert scale_leader({"kind": "sine_turn", "v": 0.2, "amplitude": 0.09, "frequency": 0.05,
                         "phase": 1.0}, s) == pytest.approx(
        {"kind": "sine_turn", "v": 0.1, "amplitude": 0.045, "frequency": 0.025, "phase": 1.0})
    assert scale_leader({"kind": "unicycle", "v": 0.1, "omega": 0.2}, s) == \
        {"kind": "unicycle", "v": 0.05, "omega": 0.1}
    arc = scale_leader({"kind": "line_arc", "radius": 0.25}, s)   # default v = 0.1 m/s
    assert arc == {"kind": "line_arc", "radius": 0.25, "v": 0.05}
    assert scale_leader([{"kind": "line", "v": 0.1}], s) == [{"kind": "line", "v": 0.05}]
    with pytest.raises(ConfigError, match=r"controller.leader.kind"):
        scale_leader({"kind": "ellipse", "A": 1.0}, s)
    raw = _raw("c")
    raw["sensors"] = {"camera": {"rate": 10.0, "noise_rho": 0.01}}
    raw["effects"] = {"controller_rate": 10.0, "message_delay": 0.1, "message_loss": 0.1,
                      "command_delay": 0.1}
    out = time_scale_dict(raw, s)
    assert out["sensors"]["camera"] == {"rate": 5.0, "noise_rho": 0.01}
    assert out["effects"] == {"controller_rate": 5.0, "message_delay": 0.2, "message_loss": 0.1,
                              "command_delay": 0.2}
    assert time_scale_dict(raw, 1.0) == raw                     # s = 1: nothing changes
    with pytest.raises(ConfigError, match="reference"):
        time_scale_dict({**raw, "reference": {"kind": "circle"}}, s)
    with pytest.raises(ConfigError, match=r"controller.offsets"):
        scale_controller({"name": "s001_cascade", "offsets": [[0.5, 0.0]]}, s)
    with pytest.raises(ConfigError, match=r"controller.leader.kind"):
        scale_controller({"name": "s003_apf_chain", "leader": {"kind": "ellipse"}}, s)
    with pytest.raises(ConfigError, match=r"controller.followers\[0\].foo"):
        scale_controller({"name": "s004_fov", "followers": [{"follower": 1, "leader": 0,
                                                             "foo": 1.0}]}, s)
    pairs = scale_controller({"name": "s001_lpsi", "alpha1": 1.0,
                              "pairs": [{"follower": 1, "leader": 0, "l_d": 0.3,
                                         "psi_d_deg": 210.0}]}, s)
    assert pairs["alpha1"] == 0.5 and pairs["pairs"][0]["l_d"] == 0.3


def test_cli_time_scale_option(tmp_path, capsys):
    for bad in ("0", "-1", "1.5", "abc", "nan"):
        assert main(["run", "s004_study_c", "--time-scale", bad, "--out",
                     str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: --time-scale: ") and err.count("\n") == 1
        assert main(["check", "s004_study_c", "--time-scale", bad]) == 2
        capsys.readouterr()
    assert not (tmp_path / "x").exists()
    assert main(["check", "s004_study_c", "--time-scale", "0.15"]) == 0
    out = capsys.readouterr().out
    assert "slowed by 0.15" in out and "all 14 conditions hold" in out


@pytest.mark.slow
def test_cli_run_records_the_factor(tmp_path, capsys):
    import json

    assert main(["run", "s004_study_c", "--time-scale", "0.5", "--out", str(tmp_path / "r"),
                 "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "warning: time scale s = 0.5: the run is slowed by 0.5" in out
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["time_scale"] == 0.5 and metrics["duration"] == pytest.approx(64.8)


# --- the factors fit the robots ----------------------------------------------------------------

@pytest.mark.parametrize("study", "abc")
def test_factors_fit_the_robots_and_keep_every_condition(study):
    s = FACTORS[study]
    original, slowed = load_scenario(_path(study)), load_time_scaled(_path(study), s)
    ctrl0, ctrl = original.make_controller(), slowed.make_controller()
    spec = ROBOTS[slowed.robots[0].name]
    assert all(r.name == spec.name for r in slowed.robots)
    top = spec.motor.no_load_speed * spec.wheel_radius               # r ω₀: 0.197, 0.242 m/s
    omega_top = 2 * top / spec.wheel_separation                       # in place: 2.46, 1.69 rad/s
    for f, _ in ctrl.pairs:
        p = ctrl.follower_params(f)
        assert max(p[k] for k in SPEED_KEYS) <= SPEED_CAP + 1e-12
        assert (p["u_F_bar"] + p["omega_F_bar"] * spec.wheel_separation / 2) \
            <= WHEEL_MARGIN * top
        assert p["omega_F_bar"] <= omega_top and p["omega_F_bar"] <= spec.omega_max
    for motion in ctrl.motions.values():
        assert motion.speed_sup() <= SPEED_CAP and motion.omega_sup() <= omega_top
    # every condition holds or fails as before, with its margin x s (same-unit ratios)
    r0, r1 = ctrl0.feasibility(), ctrl.feasibility()
    assert [c.equation for c in r0.conditions] == [c.equation for c in r1.conditions]
    for c0, c1 in zip(r0.conditions, r1.conditions):
        assert c0.holds == c1.holds, c0.equation
        scale = c1.rhs / c0.rhs if c0.rhs else 1.0                    # 1 (geometry) or s
        assert scale == pytest.approx(1.0) or scale == pytest.approx(s), c0.equation
        assert c1.lhs == pytest.approx(c0.lhs * scale, rel=1e-9, abs=1e-12), c0.equation


# --- the studies, slowed: kinematic (same paths) and MuJoCo (what contact physics changes) -------

def _same_events(orig, slowed, s: float, f: int, tol: float) -> None:
    """The same losses and regains of follower f, at times × 1/s within ``tol`` [s] of the
    original clock."""
    for k in range(2):
        a, b = _events(orig.records, f)[k], _events(slowed.records, f)[k]
        assert len(a) == len(b), (f, k, a, b * s)
        np.testing.assert_allclose(b * s, a, atol=tol)


def _leader_drift(result) -> float:
    """max |p_L − exact pose of L's open-loop motion| [m] over the run."""
    motion = result.scenario.make_controller().motions[0]
    rec = result.records
    exact = motion.poses(rec["t"], rec["pose"][0, 0])
    return float(np.max(np.hypot(*(rec["pose"][:, 0, :2] - exact[:, :2]).T)))


def _rms_rho(rec, f: int, j: int) -> float:
    return float(np.sqrt(np.mean((_true_rho(rec, f, j) - 1.0) ** 2)))


def _motor_saturation(rec) -> np.ndarray:
    """Per robot, the fraction of steps in which a motor hit its supply voltage."""
    return np.mean(np.any(rec["saturated"], axis=2), axis=0)


@pytest.mark.slow
def test_study_a_slowed_kinematic_traces_the_same_paths():
    """s = 0.18, 1667 s (wall: original 3.3 s, slowed 20-29 s). Paths within 0.008 m (L) and
    0.062 m (F); losses at 94.95, 225.0 s and regains at 97.3, 227.65 s (orig.) become
    527.05, 1249.9 s and 540.15, 1264.25 s (× s: 94.87, 224.98, 97.23, 227.57 s)."""
    s, runs = FACTORS["a"], _runs("a")
    orig, slow = runs["orig"], runs["kinematic"]
    assert np.all(_path_deviation(orig, slow, s) < [0.03, 0.12])
    _same_events(orig, slow, s, 1, tol=0.3)
    assert len(_events(slow.records, 1)[0]) == 2
    assert slow.collisions == [] and _clearance(slow, 1) > 0.08      # 0.119 m (orig. 0.122)
    assert _rms_rho(slow.records, 1, 0) == pytest.approx(_rms_rho(orig.records, 1, 0), abs=0.01)


@pytest.mark.slow
def test_study_a_on_mujoco_no_collision_losses_regained_but_l_drifts():
    """MuJoCo, s = 0.18 (wall 21-26 s for 1667 s simulated, 65-80x real time).

    Survives: no collision; every loss regained and F tracking L at the end (|ρ − ρ_d|
    0.090 m, as on the kinematic twin); F's clearance 0.155 m (kinematic 0.119 m); no
    motor saturation; the controller's own saturation never acts.
    Changes: L, driven open loop, drifts off its commanded path — 0.25 m by t = 1231 s over
    its 60 m (kinematic 0.002 m): the castor drag and the wheel-speed loop turn its
    0.016 rad/s yaw-rate command into a slightly different one. L then passes the second
    kite 0.037 m (body-radius disc) from it instead of 0.20 m, and the kite comes between F
    and L: F loses L at 1231.75 s with L inside the field of view (α = −11°, ρ = 1.21 m:
    the line of sight is blocked), 18 s earlier than on the kinematic twin, regains it at
    1245.7 s and loses it 0.75 s later the thesis's way (R_SF, α past −35°). So 3 losses
    (521.9, 1231.75, 1246.45 s) and 3 regains (544.15, 1245.7, 1271.45 s) instead of 2 and
    2; the first loss is the kinematic one (R_SF at the first kite, 521.9 vs 527.05 s).
    RMS(ρ − ρ_d) 0.183 m over the run (kinematic 0.123 m). Wheel slip (wheels whose rim
    moves faster than 1 cm/s): median 0.5 %, 99th percentile 0.5 %, max 0.69 (a
    transient)."""
    runs = _runs("a")
    kin, mj = runs["kinematic"], runs["mujoco"]
    rec = mj.records
    assert mj.collisions == []
    losses, regains = _events(rec, 1)
    assert 2 <= len(losses) <= 4 and len(regains) == len(losses)     # measured 3 and 3
    assert np.all(regains > losses)
    assert rec["info_visible"][-1, 1] == 1 and rec["info_mode"][-1, 1] == TRACKING
    assert _clearance(mj, 1) > 0.08                                   # 0.155 m
    assert _clearance(mj, 0) > 0.0                                    # 0.037 m (kin. 0.204)
    assert _leader_drift(kin) < 0.01                    # 0.002 m
    assert 0.1 < _leader_drift(mj) < 0.5                # 0.251 m
    assert _rms_rho(rec, 1, 0) < 0.25                                 # 0.183 (kin. 0.123)
    assert _rms_rho(rec, 1, 0) > _rms_rho(kin.records, 1, 0)
    assert np.all(_motor_saturation(rec) == 0.0)
    assert rec["info_saturated"][:, 1].sum() == 0
    slip = _moving_slip(rec)
    assert np.percentile(slip, 99) < 0.02 and slip.max() < 1.0        # 0.0049, 0.69


@pytest.mark.slow
def test_study_b_slowed_kinematic_traces_the_same_paths():
    """s = 0.13, 528 s (wall: original 1.0 s, slowed 8 s). Paths within 0.19 / 0.17 / 0.32 m
    (L / F1 / F2): most of it is the ORIGINAL run's error, not the slowed one's — L's
    piecewise-constant commands switch between control steps (segment ends are not
    multiples of 0.05 s) and the runner holds each command for a whole step, so the original
    L ends 0.18 m from the exact path of its motion, the slowed L 0.002 m; F2 (1.14 m/s,
    5.7 cm a step) amplifies it. The same losses: F1 1 (32.4 s orig.; slowed × s 32.68 s),
    F2 5, all regained, event times within 1.4 s orig. F1's clearance 0.038 m (orig. 0.071
    m): the finer sampling brings it 3 cm nearer the kite at T3."""
    s, runs = FACTORS["b"], _runs("b")
    orig, slow = runs["orig"], runs["kinematic"]
    assert np.all(_path_deviation(orig, slow, s) < [0.3, 0.3, 0.45])
    _same_events(orig, slow, s, 1, tol=0.5)
    _same_events(orig, slow, s, 2, tol=2.0)
    assert _leader_drift(orig) > 0.1 and _leader_drift(slow) < 0.01   # 0.18, 0.002 m
    assert slow.collisions == [] and min(_clearance(slow, i) for i in range(3)) > 0.0


@pytest.mark.slow
def test_study_b_on_mujoco_every_loss_regained_no_collision():
    """MuJoCo, s = 0.13 (wall 10 s for 528 s simulated, 3 Waffle Pis).

    Survives: no collision (MuJoCo's contacts); F1 and F2 regain every loss and end tracking
    at ρ_d (|ρ − ρ_d| < 0.05 m in the last 5 s); F2 loses F1 5 times (kinematic 5); RMS(ρ −
    ρ_d) 0.149 / 0.144 m (kinematic 0.146 / 0.141 m).
    Changes: F1 loses L once more, briefly (152.2-153.2 s, in the S-bend): 2 losses instead
    of 1. F1's centre comes to the body radius (0.245 m) of the kite at T3 (body-radius-disc
    clearance −0.00002 m; kinematic 0.038 m) — the chassis is a box, not that disc, and no
    contact happens. F2's motors saturate in 22 steps (0.2 % of the run; never L's or F1's),
    at the switches of Table 1 and at regains, where ω jumps while F2 runs at up to 0.15
    m/s. Wheel slip: median 0.6 %, 99th percentile 2.8 %, max 1.16 (F2 turning in place in
    R_SF). F2's path is up to 0.48 m from the kinematic twin's; L's 0.055 m."""
    runs = _runs("b")
    kin, mj = runs["kinematic"], runs["mujoco"]
    rec, t = mj.records, mj.records["t"]
    assert mj.collisions == []
    for f, j, count in ((1, 0, (1, 3)), (2, 1, (3, 8))):             # measured 2 and 5
        losses, regains = _events(rec, f)
        assert count[0] <= len(losses) <= count[1], (f, losses)
        assert len(regains) == len(losses) and np.all(regains > losses)
        assert rec["info_mode"][-1, f] == TRACKING
        assert np.max(np.abs(_true_rho(rec, f, j)[t > t[-1] - 5.0] - 1.0)) < 0.05
        assert _rms_rho(rec, f, j) < 0.2                              # 0.149, 0.144
    assert len(_events(rec, 2)[0]) == len(_events(kin.records, 2)[0])   # F2: 5 = 5
    assert min(_clearance(mj, i) for i in range(3)) > -0.03           # -0.00002 m (F1)
    sat = _motor_saturation(rec)
    assert sat[0] == 0.0 and sat[1] == 0.0 and 0.0 < sat[2] < 0.01    # 0.0021
    slip = _moving_slip(rec)
    assert np.percentile(slip, 99) < 0.06 and slip.max() < 2.0        # 0.028, 1.16


@pytest.mark.slow
def test_study_c_slowed_kinematic_traces_the_same_paths():
    """s = 0.15, 216 s (wall: original 0.3 s, slowed 1.7-2.9 s). Paths within 0.078 / 0.084 m
    (L / F; the original L is 0.072 m off its exact path, the slowed one 0.007 m); the one
    loss at 15.25 s becomes 101.65 s (× s 15.25 s); F stopped from then on, in both."""
    s, runs = FACTORS["c"], _runs("c")
    orig, slow = runs["orig"], runs["kinematic"]
    assert np.all(_path_deviation(orig, slow, s) < 0.15)
    _same_events(orig, slow, s, 1, tol=0.2)
    for r in (orig, slow):
        assert r.records["info_mode"][-1, 1] == STOPPED


@pytest.mark.slow
def test_study_c_on_mujoco_fails_the_same_way():
    """MuJoCo, s = 0.15 (wall 2.7 s for 216 s simulated). The thesis's failure survives
    contact physics: F loses L once, at 101.1 s (× s 15.17 s; kinematic 101.65 s), in the
    first corner, drives to the last detected position, stops there for good (mode "stopped"
    from then to the end) and never sees L again. No collision (the unslowed run on MuJoCo
    drives L into the wall: 0.25 m/s is beyond a Burger); no motor saturation; F's
    clearance 0.152 m (kinematic 0.151 m); L 0.067 m from its exact path (kinematic 0.007
    m); wheel slip: median 0.5 %, 99th percentile 0.6 %, max 0.54."""
    s, runs = FACTORS["c"], _runs("c")
    mj = runs["mujoco"]
    rec, t = mj.records, mj.records["t"]
    assert mj.collisions == []
    losses, regains = _events(rec, 1)
    assert len(losses) == 1 and len(regains) == 0
    assert 10.0 <= losses[0] * s <= 17.0                              # 15.17 s orig.
    mode = rec["info_mode"][:, 1]
    stop = int(np.argmax(mode == STOPPED))
    assert t[stop] > losses[0] and np.all(mode[stop:] == STOPPED)
    P = rec["pose"]
    assert np.hypot(*(P[-1, 1, :2] - P[stop, 1, :2])) < 0.01         # F does not move again
    assert np.all(rec["info_visible"][stop:, 1] == 0)
    assert np.all(_motor_saturation(rec) == 0.0)
    assert _clearance(mj, 1) > 0.1 and _clearance(mj, 0) > 0.1       # 0.152, 0.236 m
    slip = _moving_slip(rec)
    assert np.percentile(slip, 99) < 0.02 and slip.max() < 1.0        # 0.0062, 0.54


@pytest.mark.slow
def test_unslowed_studies_are_beyond_the_turtlebots_on_mujoco():
    """Why slow (MuJoCo, s = 1; wall 1.7, 1.3, 0.45 s): L's motors saturate in 100 %, 81 %
    and 100 % of the steps of Studies A, B, C (u_L = 0.2 m/s on a Burger whose top is 0.197
    m/s; 0.22 m/s on a Waffle Pi turning at 0.367 rad/s needs 0.273 m/s of a 0.242 m/s
    wheel; 0.25 m/s on a Burger). L cannot drive its path: in Study A it misses the
    meander's turns, F loses it for good (1 loss, no regain) and L leaves the 50 m floor
    at t = 151.95 s (the run diverges); in Study B L hits the kite inside its turn T2
    (obstacle 13, 13.85 s); in Study C L hits the corridor's wall (17.25 s)."""
    for study, robot_obstacle in (("a", None), ("b", 13), ("c", 1)):
        r = run(load_scenario(_path(study)), backend="mujoco", progress=False, verbose=False)
        assert np.mean(np.any(r.records["saturated"][:, 0], axis=1)) > 0.7      # L saturated
        if robot_obstacle is None:
            assert r.diverged is not None and "left the arena" in str(r.diverged)
            losses, regains = _events(r.records, 1)
            assert len(losses) >= 1 and len(regains) < len(losses)
        else:
            assert any(c.get("robot") == 0 and c.get("obstacle") == robot_obstacle
                       for c in r.collisions), r.collisions
