"""Seed 004 Simulation Studies A-C on the kinematic twin: envs/s004_study_{a,b,c}.toml run
through `formation_mj.pipeline.runner`, and the thesis's claims computed from the records
(the camera and the polygonal obstacles of the runner; the truth of ρ, α and of the
obstacle distance from the recorded poses and the scenario's obstacles). The numbers quoted
in the comments were measured; the assertions keep a margin.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from formation_mj.control.controllers.s004_fov import RECOVERING, STOPPED, TRACKING, FOVFollower
from formation_mj.physics.footprints import disc_obstacle_gap
from formation_mj.pipeline.runner import run
from formation_mj.pipeline.scenario import load_scenario

ENVS = Path(__file__).resolve().parent.parent / "envs"
DEG = math.pi / 180
_CACHE: dict = {}


def _scenario(study: str):
    return load_scenario(ENVS / f"s004_study_{study}.toml")


def _result(study: str):
    if study not in _CACHE:
        result = run(_scenario(study), progress=False, verbose=False)
        assert result.ok
        _CACHE[study] = result
    return _CACHE[study]


def _episodes(flag) -> list[tuple[int, int]]:
    """(first, one past the last) index of every run of True."""
    flag = np.asarray(flag, dtype=bool).astype(int)
    d = np.diff(np.concatenate([[0], flag, [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _true_rho_alpha(rec, f: int, j: int) -> tuple[np.ndarray, np.ndarray]:
    """ρ, α of robot j in robot f's frame from the true poses, seed 004 (2.5)-(2.7)."""
    P = rec["pose"]
    d = P[:, j, :2] - P[:, f, :2]
    th = P[:, f, 2]
    x = np.cos(th) * d[:, 0] + np.sin(th) * d[:, 1]
    y = -np.sin(th) * d[:, 0] + np.cos(th) * d[:, 1]
    return np.hypot(x, y), np.arctan2(y, x)


def _obstacle_distance(result, f: int) -> np.ndarray:
    """True distance [m] from robot f's centre to the nearest obstacle outline (all around,
    seed 004 (2.15)); a centre inside an obstacle is a collision, which the runner reports."""
    pts = result.records["pose"][:, f, :2]
    best = np.full(len(pts), np.inf)
    for o in result.scenario.obstacles:
        outline = o.outline()
        if outline is None:   # a cylinder
            best = np.minimum(best, [disc_obstacle_gap(x, y, 0.0, o) for x, y in pts])
            continue
        a, b = outline, np.roll(outline, -1, axis=0)                       # edges a -> b
        ab = b - a
        ap = pts[:, None, :] - a[None, :, :]
        s = np.clip(np.sum(ap * ab, axis=2) / np.sum(ab * ab, axis=1), 0.0, 1.0)
        closest = a[None] + s[..., None] * ab[None]
        best = np.minimum(best, np.min(np.hypot(*(pts[:, None, :] - closest).transpose(2, 0, 1)),
                                       axis=1))
    return best


def _limits(result, f: int) -> dict:
    return result.scenario.make_controller().follower_params(f)


# --- the scenario files -----------------------------------------------------------------------

def test_study_files_carry_the_thesis_tables():
    a, b, c = (_scenario(s) for s in "abc")
    assert (a.duration, b.duration, c.duration) == (300.0, 68.599, 32.4)
    np.testing.assert_allclose([[p.x, p.y, p.theta] for p in a.placements],
                               [[0, 0, math.pi / 4], [-1, -1, math.pi / 6]], atol=1e-6)
    np.testing.assert_allclose([[p.x, p.y, p.theta] for p in b.placements],
                               [[4, 0.8, 0], [2.5, 0.8, 0], [1, 0.8, 0]])
    np.testing.assert_allclose([c.placements[1].x, c.placements[1].y, c.placements[1].theta],
                               [0.5, -3.5, math.pi / 4], atol=1e-6)
    ca = a.make_controller()
    assert ca.params() == pytest.approx({k: p.default for k, p in FOVFollower.PARAMS.items()},
                                        abs=1e-6)                          # Tables 3-6
    assert ca.motions[0].command(10.0)[1] == pytest.approx(0.09 * math.sin(0.5))   # (4.1)
    cb = b.make_controller()
    assert cb.leaders_of(2) == (1,) and cb.leaders_of(1) == (0,)          # the snake
    f1, f2 = cb.follower_params(1), cb.follower_params(2)                  # Tables 7-10
    assert (f1["u_F_bar"], f1["k_rho"], f1["k_alpha_o"], f1["u_avoid"], f1["u_follow"]) == \
        (0.8, 0.0053, 2.0, 0.3, 0.3)
    assert (f2["u_F_bar"], f2["u_L_bar"], f2["k_rho"], f2["k_alpha_o"], f2["u_avoid"],
            f2["u_follow"]) == (1.3, 0.8, 0.0024, 1.0, 0.5, 0.5)
    assert f1["alpha_max"] == pytest.approx(45 * DEG) and f1["rho_o_safe"] == 0.4
    pc = c.make_controller().params()                                      # Tables 11-14
    assert (pc["rho_min"], pc["rho_max"], pc["alpha_max"], pc["u_F_bar"], pc["k_rho"],
            pc["k_alpha"], pc["rho_o_sen"], pc["k_alpha_o"], pc["u_avoid"]) == \
        (0.4, 1.5, 0.4, 1.0, 0.015, 0.3, 0.4, 2.0, 0.5)
    assert any(o.kind == "polygon" for o in a.obstacles) and len(a.obstacles) >= 10


def test_feasibility_of_the_studies():
    """Tables 3-6 and 11-14 satisfy (3.7)-(3.8), (3.18), (3.22)-(3.23), (3.35)-(3.36) as
    printed; Table 8's k_rho = 0.0024 of F2 is 0.6 % above its (3.7) bound 0.0023848 (the
    thesis rounded it up), the only failure of Study B."""
    assert _scenario("a").make_controller().feasibility().ok
    assert _scenario("c").make_controller().feasibility().ok
    rep = _scenario("b").make_controller().feasibility()
    assert [c.equation for c in rep.failed] == ["seed 004 (3.7) robot 2"]
    assert rep.failed[0].rhs == pytest.approx((1.3 * math.cos(45 * DEG) - 0.8) / 50, rel=1e-5)


# --- Study A ----------------------------------------------------------------------------------

@pytest.mark.slow
def test_study_a_two_losses_regained_rho_near_rho_d():
    """Figures 8-9: ρ near ρ_d except at a few peaks; at two of them α leaves the field of
    view, L is lost and the leader-loss strategy finds it again."""
    result = _result("a")
    rec, t = result.records, result.records["t"]
    rho, alpha = _true_rho_alpha(rec, 1, 0)
    visible = rec["info_visible"][:, 1]
    assert visible[0] == 1 and visible[-1] == 1
    losses = _episodes(visible == 0)
    assert len(losses) == 2                                 # measured: at 95.0 s and 225.0 s
    for a, b in losses:
        assert b < len(t)                                   # regained before the end
        assert 0.5 < t[b] - t[a] < 10.0                     # 2.3 s and 2.6 s
        assert np.max(np.abs(alpha[a:b])) > 35 * DEG        # the peak outside the FOV
        assert np.all(rec["info_recovering"][a + 1:b, 1] == 1.0)
        assert rec["info_mode"][b, 1] in (TRACKING, 1)      # tracking again when found
        assert np.max(rho[a:b]) > 1.3                        # the ρ peak (1.49, 1.54 m)
    later = t > 20.0
    assert np.mean(np.abs(rho[later] - 1.0) < 0.3) > 0.95   # 0.972
    assert len(_episodes((np.abs(rho - 1.0) > 0.3) & later)) <= 3   # a few peaks (2)
    assert np.all((rho >= 0.6) & (rho <= 2.5))              # never beyond the camera's range


@pytest.mark.slow
def test_study_a_obstacles_dip_below_safe_but_nothing_is_hit_and_bounds_hold():
    """Figures 10-12: the obstacle distance dips briefly below ρ_o,safe (R_SF/R_SB) but F
    hits nothing; |u_F| ≤ ū_F and |ω_F| ≤ ω̄_F throughout (the law itself stays inside)."""
    result = _result("a")
    rec = result.records
    d = _obstacle_distance(result, 1)
    body = result.scenario.robots[1].body_radius
    below = _episodes(d < 0.3)
    assert 1 <= len(below) <= 10                            # 6 dips, 10.6 s of 300 s
    assert sum(b - a for a, b in below) * result.scenario.control_dt < 30.0
    assert d.min() > body + 0.05                            # 0.247 m > 0.125 m
    assert result.collisions == []
    assert _obstacle_distance(result, 0).min() > body       # L's path is clear too (0.325 m)
    regions = set(np.unique(rec["info_region"][:, 1]).astype(int))
    assert {1, 3} <= regions                                # R_TF and R_SF were met
    cmd = rec["cmd"][:, 1]
    assert np.max(np.abs(cmd[:, 0])) <= 0.8 and np.max(np.abs(cmd[:, 1])) <= 2.0
    assert np.max(np.abs(rec["info_u_law"][:, 1])) <= 0.8           # 0.40 m/s
    assert np.max(np.abs(rec["info_omega_law"][:, 1])) <= 2.0       # 1.64 rad/s
    assert rec["info_saturated"][:, 1].sum() == 0


# --- Study B ----------------------------------------------------------------------------------

@pytest.mark.slow
def test_study_b_f1_loses_l_once_f2_loses_f1_several_times_all_regained():
    result = _result("b")
    rec, t = result.records, result.records["t"]
    for f, j, count in ((1, 0, (1, 1)), (2, 1, (3, 8))):   # measured: 1 and 5
        visible = rec["info_visible"][:, f]
        losses = _episodes(visible == 0)
        assert count[0] <= len(losses) <= count[1], (f, len(losses))
        _, alpha = _true_rho_alpha(rec, f, j)
        for a, b in losses:
            assert b < len(t)                                # each regained
            assert np.max(np.abs(alpha[a:b])) > 45 * DEG or np.any(
                rec["info_recovering"][a:b, f] == 1.0)
        assert visible[-1] == 1 and rec["info_mode"][-1, f] == TRACKING
        rho, _ = _true_rho_alpha(rec, f, j)
        assert np.all((rho >= 0.6) & (rho <= 2.5))
        assert np.max(np.abs(rho[t > t[-1] - 2.0] - 1.0)) < 0.05   # ρ → ρ_d at the end
    assert len(_episodes(rec["info_visible"][:, 2] == 0)) > len(_episodes(rec["info_visible"][:, 1] == 0))


@pytest.mark.slow
def test_study_b_every_obstacle_avoided_and_bounds_held():
    result = _result("b")
    rec = result.records
    assert result.collisions == []
    for f in (0, 1, 2):
        body = result.scenario.robots[f].body_radius          # Waffle Pi: 0.245 m
        assert _obstacle_distance(result, f).min() > body + 0.05   # 0.305, 0.316, 0.389 m
    for f, u_bar in ((1, 0.8), (2, 1.3)):
        cmd = rec["cmd"][:, f]
        assert np.max(np.abs(cmd[:, 0])) <= u_bar and np.max(np.abs(cmd[:, 1])) <= 2.0
        assert np.max(np.abs(rec["info_u_law"][:, f])) <= u_bar      # 0.44, 1.14 m/s
        assert np.max(np.abs(rec["info_omega_law"][:, f])) <= 2.0    # 1.30, 1.89 rad/s
        assert 1 in set(np.unique(rec["info_region"][:, f]).astype(int))   # R_TF acted


# --- Study C ----------------------------------------------------------------------------------

@pytest.mark.slow
def test_study_c_the_strategy_fails_at_the_first_corner():
    """Figure 28: F loses L at the first corner, drives to the last detected position of L,
    does not see L from there and stops — the reproduction fails the same way."""
    result = _result("c")
    rec, t = result.records, result.records["t"]
    visible = rec["info_visible"][:, 1]
    losses = _episodes(visible == 0)
    assert len(losses) == 1                                 # lost once, never found again
    a, b = losses[0]
    assert b == len(t)
    assert 10.0 <= t[a] <= 17.0                             # in the first corner (15.25 s)
    mode = rec["info_mode"][:, 1]
    assert np.all(mode[:a] != STOPPED)
    stop = int(np.argmax(mode == STOPPED))
    assert stop > a and np.all(mode[stop:] == STOPPED)     # stopped for good (20.1 s)
    assert RECOVERING in set(mode[a:stop].astype(int)) or 1 in set(mode[a:stop].astype(int))
    P = rec["pose"]
    last_seen_L = P[a - 1, 0, :2]                          # L where it was last detected
    np.testing.assert_allclose(rec["target"][a:stop, 1], np.repeat(last_seen_L[None], stop - a, 0),
                               atol=1e-9)                  # the goal of Table 2, held
    # F stops when it has passed the normal through the goal (0.18 m off it: the avoidance
    # of Table 2 pushed it aside on the way)
    assert np.hypot(*(P[stop, 1, :2] - last_seen_L)) < 0.25
    assert np.hypot(*(P[-1, 1, :2] - P[stop, 1, :2])) < 1e-9     # F does not move again
    rho, alpha = _true_rho_alpha(rec, 1, 0)
    spec = result.scenario.make_controller().camera_spec()
    # from there L is never in view: outside the FOV or behind the corridor's wall
    assert np.all((np.abs(alpha[stop:]) > spec.alpha_max) | (rho[stop:] > spec.rho_max)
                  | (rec["info_visible"][stop:, 1] == 0))
    assert rho[-1] > 2.0                                   # L has gone on (4.4 m)
    assert result.collisions == []
    cmd = rec["cmd"][:, 1]
    assert np.max(np.abs(cmd[:, 0])) <= 1.0 and np.max(np.abs(cmd[:, 1])) <= 2.0


# --- the figures script -----------------------------------------------------------------------

@pytest.mark.slow
def test_figures_script_draws_from_a_run_folder(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "s004_figures", Path(__file__).resolve().parent.parent / "baselines" / "s004_figures.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "run_c"
    result = run(ENVS / "s004_study_c.toml", out_dir=out, progress=False, verbose=False)
    assert result.ok
    written = module.make_figures(out)
    names = {p.name for p in written}
    assert names == {"s004_xy.png", "s004_rho.png", "s004_alpha.png", "s004_u.png",
                     "s004_omega.png", "s004_obstacle_distance.png",
                     "s004_obstacle_bearing.png", "s004_mode.png"}
    assert all(p.parent == out / "plots" and p.stat().st_size > 10_000 for p in written)
    # the true obstacle distance of the script agrees with the test's own
    d = module.true_obstacle_distance(result.records["pose"][:, 1, :2], result.scenario.obstacles)
    np.testing.assert_allclose(d, _obstacle_distance(result, 1), atol=1e-12)
