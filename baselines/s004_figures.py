#!/usr/bin/env python3
"""Seed 004's figures (Studies A-C: Figures 7-13, 14-27, 28) from a run folder of the
``s004_fov`` controller.

    python baselines/s004_figures.py RUN_DIR [--scenario FILE] [--out DIR]

RUN_DIR is what ``formation-mj run envs/s004_study_a.toml --out RUN_DIR`` (or
``baselines/run_controller.py``) wrote: ``trajectory.npz`` (``t``, ``pose``, ``cmd`` and the
controller's ``info_<key>`` columns) and ``metrics.json`` (whose ``source`` names the
scenario file; ``--scenario`` overrides it). The scenario gives the limits (ρ_min, ρ_max,
α_min, α_max, ρ_d, ū_F, ω̄_F, ρ_o,safe, ρ_o,sen, per follower), who follows whom and the
obstacles. One PNG per figure, one row per follower, written to ``RUN_DIR/plots/`` (or
``--out``):

- ``s004_xy.png``: workspace and paths, where each follower had lost its leader (Figs. 7,
  14, 28);
- ``s004_rho.png``: ρ of the followed robot in the follower's frame — the camera's value
  where it detects it, the truth from the poses (thin) — with ρ_min, ρ_max, ρ_d (Figs. 8,
  15-17);
- ``s004_alpha.png``: α likewise, with α_min, α_max; the loss intervals shaded (Figs. 9,
  18-19);
- ``s004_u.png``, ``s004_omega.png``: the commands u_F, ω_F with ±ū_F, ±ω̄_F (the law
  before saturation dotted where it differs) (Figs. 10-11, 20-23);
- ``s004_obstacle_distance.png``: the true distance to the nearest obstacle (all around,
  (2.15)) and the one the controller used (3.15) where it knew one, with ρ_o,safe and
  ρ_o,sen, avoidance steps marked (Figs. 12, 24-25);
- ``s004_obstacle_bearing.png``: α_o of the obstacle the controller used (3.16) (Figs. 13,
  26-27);
- ``s004_mode.png``: the mode (tracking, avoiding, recovering, stopped) and the region of
  (3.13).

Drawn with matplotlib's object API on the Agg canvas, as `formation_mj.pipeline.plots`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import _needs_venv  # noqa: F401  (first: one line, not a traceback, under a Python without the package)
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a checkout too

from formation_mj.control.controllers.s004_fov import MODE_NAMES, REGION_NAMES  # noqa: E402
from formation_mj.pipeline.plots import _draw_obstacle  # noqa: E402
from formation_mj.pipeline.time_scale import load_time_scaled  # noqa: E402

NEEDED = ("t", "pose", "cmd", "info_visible", "info_rho", "info_alpha", "info_mode",
          "info_region", "info_obstacle_distance", "info_obstacle_bearing")
LOST_COLOR = "tab:red"


def _figure(rows: int, height_per_row: float = 2.6):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, max(3.0, height_per_row * rows + 0.6)), dpi=110,
                 layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.35)
    return fig, axes


def _episodes(flag) -> list[tuple[int, int]]:
    flag = np.asarray(flag, dtype=bool).astype(int)
    d = np.diff(np.concatenate([[0], flag, [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _shade_losses(ax, t, visible) -> None:
    for a, b in _episodes(visible == 0):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color=LOST_COLOR, alpha=0.12, lw=0)


def _true_rho_alpha(pose, f: int, j: int):
    d = pose[:, j, :2] - pose[:, f, :2]
    th = pose[:, f, 2]
    x = np.cos(th) * d[:, 0] + np.sin(th) * d[:, 1]
    y = -np.sin(th) * d[:, 0] + np.cos(th) * d[:, 1]
    return np.hypot(x, y), np.arctan2(y, x)


def true_obstacle_distance(points: np.ndarray, obstacles) -> np.ndarray:
    """[T] distance [m] from each point [T, 2] to the nearest obstacle outline (a cylinder:
    its circle); inf without obstacles."""
    best = np.full(len(points), np.inf)
    for o in obstacles:
        outline = o.outline()
        if outline is None:
            best = np.minimum(best, np.abs(np.hypot(points[:, 0] - o.x, points[:, 1] - o.y)
                                           - o.size[0]))
            continue
        a, ab = outline, np.roll(outline, -1, axis=0) - outline
        ap = points[:, None, :] - a[None]
        s = np.clip(np.sum(ap * ab, axis=2) / np.sum(ab * ab, axis=1), 0.0, 1.0)
        gap = points[:, None, :] - (a[None] + s[..., None] * ab[None])
        best = np.minimum(best, np.min(np.hypot(gap[..., 0], gap[..., 1]), axis=1))
    return best


def _label(f: int, j: int) -> str:
    return f"robot {f} following robot {j}"


def make_figures(run_dir: Path, scenario_path: Path | None = None,
                 out_dir: Path | None = None) -> list[Path]:
    """Write the figures of the module docstring; returns their paths."""
    run_dir = Path(run_dir)
    data = np.load(run_dir / "trajectory.npz")
    missing = [k for k in NEEDED if k not in data]
    if missing:
        raise SystemExit(f"{run_dir / 'trajectory.npz'} lacks {missing}: not a run of s004_fov "
                         "(or an info column was dropped as non-finite)")
    rec = {k: data[k] for k in data.files}
    metrics = json.loads((run_dir / "metrics.json").read_text())
    if scenario_path is None:
        source = metrics.get("source")
        if not source:
            raise SystemExit("metrics.json names no scenario file: give --scenario")
        scenario_path = Path(source)
        if not scenario_path.is_absolute() and not scenario_path.exists():
            scenario_path = Path(__file__).resolve().parent.parent / source
    # a slowed run (formation-mj run --time-scale S) draws its own, slowed, bounds
    scenario = load_time_scaled(scenario_path, metrics.get("time_scale", 1.0))
    ctrl = scenario.make_controller()
    pairs = list(ctrl.pairs)
    params = {f: ctrl.follower_params(f) for f, _ in pairs}
    out = Path(out_dir) if out_dir is not None else run_dir / "plots"
    out.mkdir(parents=True, exist_ok=True)
    t, pose, cmd = rec["t"], rec["pose"], rec["cmd"]
    written = []

    def save(fig, name):
        path = out / name
        fig.savefig(path)
        written.append(path)

    # --- workspace and paths (Figs. 7, 14, 28)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 7.0), dpi=110, layout="constrained")
    ax = fig.subplots()
    for o in scenario.obstacles:
        _draw_obstacle(ax, o)
    for i in range(pose.shape[1]):
        ax.plot(pose[:, i, 0], pose[:, i, 1], lw=1.0, label=f"robot {i}")
        ax.plot(*pose[0, i, :2], "o", color="k", ms=3)
    for f, _j in pairs:
        lost = rec["info_visible"][:, f] == 0
        ax.plot(pose[lost, f, 0], pose[lost, f, 1], ".", color=LOST_COLOR, ms=2,
                label=f"robot {f}: leader lost" if lost.any() else None)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.35)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7)
    ax.set_title(f"{scenario.name}: workspace and paths")
    save(fig, "s004_xy.png")

    # --- ρ (Figs. 8, 15-17)
    fig, axes = _figure(len(pairs))
    for ax, (f, j) in zip(axes, pairs):
        p = params[f]
        vis = rec["info_visible"][:, f] == 1
        rho_true, _ = _true_rho_alpha(pose, f, j)
        ax.plot(t, rho_true, color="0.5", lw=0.7, label="true")
        ax.plot(t, np.where(vis, rec["info_rho"][:, f], np.nan), lw=1.2, label="camera")
        for value, style, _name in ((p["rho_min"], "--", "rho_min"), (p["rho_max"], "--", "rho_max"),
                                   (p["rho_d"], ":", "rho_d")):
            ax.axhline(value, ls=style, color="k", lw=0.8)
        _shade_losses(ax, t, rec["info_visible"][:, f])
        ax.set_ylabel("rho [m]")
        ax.set_title(_label(f, j), fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    save(fig, "s004_rho.png")

    # --- α (Figs. 9, 18-19)
    fig, axes = _figure(len(pairs))
    for ax, (f, j) in zip(axes, pairs):
        p = params[f]
        vis = rec["info_visible"][:, f] == 1
        _, alpha_true = _true_rho_alpha(pose, f, j)
        ax.plot(t, np.degrees(alpha_true), color="0.5", lw=0.7, label="true")
        ax.plot(t, np.degrees(np.where(vis, rec["info_alpha"][:, f], np.nan)), lw=1.2,
                label="camera")
        for value in (p["alpha_min"], p["alpha_max"]):
            ax.axhline(math.degrees(value), ls="--", color="k", lw=0.8)
        ax.axhline(math.degrees(p["alpha_d"]), ls=":", color="k", lw=0.8)
        _shade_losses(ax, t, rec["info_visible"][:, f])
        ax.set_ylabel("alpha [deg]")
        ax.set_title(_label(f, j) + " (shaded: leader lost)", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    save(fig, "s004_alpha.png")

    # --- u, ω (Figs. 10-11, 20-23)
    for col, key, bound, unit, name in ((0, "info_u_law", "u_F_bar", "m/s", "u"),
                                        (1, "info_omega_law", "omega_F_bar", "rad/s", "omega")):
        fig, axes = _figure(len(pairs))
        for ax, (f, j) in zip(axes, pairs):
            b = params[f][bound]
            ax.plot(t, cmd[:, f, col], lw=1.0, label="command")
            if key in rec and np.any(rec[key][:, f] != cmd[:, f, col]):
                ax.plot(t, rec[key][:, f], ":", lw=0.8, label="law before saturation")
            ax.axhline(b, ls="--", color="k", lw=0.8)
            ax.axhline(-b, ls="--", color="k", lw=0.8)
            ax.set_ylabel(f"{name}_F [{unit}]")
            ax.set_title(f"{_label(f, j)}: |{name}_F| <= {b:g} {unit}", fontsize=9)
            ax.legend(fontsize=7, loc="upper right")
        axes[-1].set_xlabel("t [s]")
        save(fig, f"s004_{name}.png")

    # --- obstacle distance and bearing (Figs. 12-13, 24-27)
    fig, axes = _figure(len(pairs))
    for ax, (f, _j) in zip(axes, pairs):
        p = params[f]
        known = rec["info_region"][:, f] != 0
        ax.plot(t, true_obstacle_distance(pose[:, f, :2], scenario.obstacles), lw=1.0,
                label="true nearest (all around)")
        ax.plot(t, np.where(known, rec["info_obstacle_distance"][:, f], np.nan), ".", ms=2,
                label="used by the controller (in a region)")
        ax.axhline(p["rho_o_safe"], ls="--", color="tab:red", lw=0.8)
        ax.axhline(p["rho_o_sen"], ls=":", color="k", lw=0.8)
        body = scenario.robots[f].body_radius
        ax.axhline(body, ls="-", color="tab:red", lw=0.6, alpha=0.6)
        ax.set_ylim(0.0, max(2.0 * p["rho_o_sen"], 1.0))
        ax.set_ylabel("rho_o [m]")
        ax.set_title(f"robot {f}: rho_o,safe = {p['rho_o_safe']:g} m (dashed), rho_o,sen = "
                     f"{p['rho_o_sen']:g} m (dotted), body radius {body:g} m", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    save(fig, "s004_obstacle_distance.png")

    fig, axes = _figure(len(pairs))
    for ax, (f, _j) in zip(axes, pairs):
        known = rec["info_region"][:, f] != 0
        ax.plot(t, np.degrees(np.where(known, rec["info_obstacle_bearing"][:, f], np.nan)), ".",
                ms=2)
        for value in (-90.0, 90.0):
            ax.axhline(value, ls=":", color="k", lw=0.8)
        ax.set_ylim(-185, 185)
        ax.set_ylabel("alpha_o [deg]")
        ax.set_title(f"robot {f}: bearing of the nearest obstacle (while in a region)",
                     fontsize=9)
    axes[-1].set_xlabel("t [s]")
    save(fig, "s004_obstacle_bearing.png")

    # --- mode and region
    fig, axes = _figure(len(pairs))
    for ax, (f, j) in zip(axes, pairs):
        ax.step(t, rec["info_mode"][:, f], where="post", lw=1.0, label="mode")
        ax.step(t, 4.5 + rec["info_region"][:, f] * 0.5, where="post", lw=0.8, label="region")
        ticks = sorted(k for k in MODE_NAMES if k >= 0)
        rticks = [4.5 + 0.5 * k for k in sorted(REGION_NAMES)]
        ax.set_yticks(ticks + rticks)
        ax.set_yticklabels([MODE_NAMES[k] for k in ticks] + [REGION_NAMES[k] for k in
                                                             sorted(REGION_NAMES)], fontsize=7)
        _shade_losses(ax, t, rec["info_visible"][:, f])
        ax.set_title(_label(f, j), fontsize=9)
    axes[-1].set_xlabel("t [s]")
    save(fig, "s004_mode.png")
    return written


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--scenario", type=Path, default=None,
                        help="the scenario file (default: metrics.json's source)")
    parser.add_argument("--out", type=Path, default=None, help="default: RUN_DIR/plots")
    args = parser.parse_args(argv)
    for path in make_figures(args.run_dir, args.scenario, args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
