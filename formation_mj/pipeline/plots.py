"""Figures of a run in the papers' style (seed 000 Figs.: xy paths, errors, inputs vs limits).

Drawn with matplotlib's object API on the Agg canvas (no pyplot, no display, no global
backend switch), one PNG per figure under ``DIR/plots/``:

- ``xy.png``: the reference path (dashed) and each robot's path, start (o) and end (■), the
  robots' final targets (×), the scenario's obstacles (grey) and where each collision began
  (red ✱: between the two robots, or at the robot that hit an obstacle);
- ``errors.png``: position error |p_i − target_i| vs time, linear and logarithmic, with the
  5 cm settling threshold;
- ``velocities.png``: measured v(t) and ω(t) per robot (the controller's command thin)
  against ±v_max and ±ω_max (dashed);
- ``payload.png`` (with a payload): box height, tilt and the carriers' contact forces.

Long runs are drawn from at most `MAX_PLOT_POINTS` samples per curve (every k-th record,
the last one kept): a figure cannot show more, and matplotlib would hold every point.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formation_mj.physics.world import Obstacle
from formation_mj.pipeline.metrics import DROP_TILT, SETTLING_THRESHOLD, position_errors

MAX_PLOT_POINTS = 20_000
OBSTACLE_COLOR = "0.55"
COLLISION_STYLE = dict(marker="*", color="red", ms=13, mec="k", mew=0.6, ls="none")


def _figure(rows: int = 1, height: float = 4.0):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, height), dpi=110, layout="constrained")
    axes = fig.subplots(rows, 1, sharex=rows > 1, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.35)
    return fig, axes


def _colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _label(i: int, n: int) -> str:
    return "robot" if n == 1 else f"robot {i}"


def _draw_obstacle(ax, obstacle: Obstacle) -> None:
    """Its footprint: a disc for a cylinder, a rotated rectangle (half sizes x, y) for a box
    or a wall, the outline of a polygon (`formation_mj.physics.world.Obstacle`)."""
    from matplotlib.patches import Circle, Polygon, Rectangle

    style = dict(facecolor=OBSTACLE_COLOR, edgecolor="k", lw=0.6, alpha=0.8)
    if obstacle.kind == "cylinder":
        ax.add_patch(Circle((obstacle.x, obstacle.y), obstacle.size[0], **style))
    elif obstacle.kind == "polygon":
        outline = obstacle.outline()
        assert outline is not None  # (None only for a cylinder)
        ax.add_patch(Polygon(outline, closed=True, **style))
    else:
        hx, hy = obstacle.size[0], obstacle.size[1]
        ax.add_patch(Rectangle((obstacle.x - hx, obstacle.y - hy), 2 * hx, 2 * hy,
                               angle=float(np.degrees(obstacle.yaw)), rotation_point="center",
                               **style))


def _collision_points(t: np.ndarray, pose: np.ndarray,
                      collisions: Sequence[Mapping[str, Any]]) -> np.ndarray:
    """[M, 2] where each collision began: the two robots' midpoint, or the robot's position."""
    points = []
    for c in collisions:
        k = min(int(np.searchsorted(t, c["t_start"] - 1e-9)), len(t) - 1)
        who = list(c["robots"]) if "robots" in c else [c["robot"]]
        points.append(pose[k, who, :2].mean(axis=0))
    return np.array(points).reshape(-1, 2)


def plot_xy(path: Path, t: np.ndarray, pose: np.ndarray, target: np.ndarray,
            reference_xy: np.ndarray | None = None, title: str = "",
            obstacles: Sequence[Obstacle] = (),
            collisions: Sequence[Mapping[str, Any]] = ()) -> Path:
    xy_figure(t, pose, target, reference_xy, title, obstacles, collisions).savefig(path)
    return path


def xy_figure(t: np.ndarray, pose: np.ndarray, target: np.ndarray,
              reference_xy: np.ndarray | None = None, title: str = "",
              obstacles: Sequence[Obstacle] = (),
              collisions: Sequence[Mapping[str, Any]] = ()):
    """The figure of ``xy.png`` (a matplotlib `Figure`): paths, obstacles, collisions."""
    fig, (ax,) = _figure(height=6.0)
    n = pose.shape[1]
    for obstacle in obstacles:
        _draw_obstacle(ax, obstacle)
    if obstacles:
        ax.plot([], [], "s", color=OBSTACLE_COLOR, mec="k", label="obstacle")
    if reference_xy is not None:
        ax.plot(reference_xy[:, 0], reference_xy[:, 1], "k--", lw=1.0, label="reference")
    for i, c in enumerate(_colors(n)):
        ax.plot(pose[:, i, 0], pose[:, i, 1], color=c, lw=1.4, label=_label(i, n))
        ax.plot(pose[0, i, 0], pose[0, i, 1], "o", color=c, ms=6, mfc="none")
        ax.plot(pose[-1, i, 0], pose[-1, i, 1], "s", color=c, ms=6)
        ax.plot(target[-1, i, 0], target[-1, i, 1], "x", color="k", ms=6)
    if n >= 3:  # the final formation, robots joined in order
        ring = np.concatenate([pose[-1, :, :2], pose[-1, :1, :2]])
        ax.plot(ring[:, 0], ring[:, 1], color="0.4", lw=0.8, ls=":", label="final formation")
    if len(collisions):
        where = _collision_points(t, pose, collisions)
        ax.plot(where[:, 0], where[:, 1], **COLLISION_STYLE, zorder=5,
                label=f"collision ({len(collisions)})")
    ax.plot([], [], "ko", mfc="none", label="start")
    ax.plot([], [], "ks", label="end")
    ax.plot([], [], "kx", label="final target")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title or "paths")
    ax.legend(fontsize=8, loc="best")
    return fig


def plot_errors(path: Path, t: np.ndarray, pose: np.ndarray, target: np.ndarray,
                title: str = "") -> Path:
    err = position_errors(pose, target)
    fig, (ax, ax_log) = _figure(rows=2, height=6.0)
    n = err.shape[1]
    for i, c in enumerate(_colors(n)):
        ax.plot(t, err[:, i], color=c, lw=1.2, label=_label(i, n))
        ax_log.semilogy(t, np.maximum(err[:, i], 1e-6), color=c, lw=1.2)
    for a in (ax, ax_log):
        a.axhline(SETTLING_THRESHOLD, color="r", ls="--", lw=1.0,
                  label=f"{SETTLING_THRESHOLD * 100:g} cm")
        a.set_ylabel("D [m]")
    ax_log.set_xlabel("t [s]")
    ax.set_title(title or "position error |p_i − p_i,des|")
    ax.legend(fontsize=8, loc="best")
    fig.savefig(path)
    return path


def plot_velocities(path: Path, t: np.ndarray, vel: np.ndarray, cmd: np.ndarray,
                    v_max: Sequence[float], omega_max: Sequence[float],
                    title: str = "") -> Path:
    fig, (ax_v, ax_w) = _figure(rows=2, height=6.0)
    n = vel.shape[1]
    for i, c in enumerate(_colors(n)):
        ax_v.plot(t, cmd[:, i, 0], color=c, lw=0.6, alpha=0.6)
        ax_v.plot(t, vel[:, i, 0], color=c, lw=1.2, label=_label(i, n))
        ax_w.plot(t, cmd[:, i, 1], color=c, lw=0.6, alpha=0.6)
        ax_w.plot(t, vel[:, i, 1], color=c, lw=1.2)
    for ax, limits, name in ((ax_v, v_max, "v_max"), (ax_w, omega_max, "ω_max")):
        for _k, lim in enumerate(sorted(set(float(x) for x in limits))):
            label = f"±{name} = {lim:g}"
            ax.axhline(lim, color="r", ls="--", lw=1.0, label=label)
            ax.axhline(-lim, color="r", ls="--", lw=1.0)
    ax_v.set_ylabel("v [m/s]")
    ax_w.set_ylabel("ω [rad/s]")
    ax_w.set_xlabel("t [s]")
    ax_v.set_title(title or "control inputs (thick: measured, thin: commanded) and limits")
    ax_v.legend(fontsize=8, loc="best")
    ax_w.legend(fontsize=8, loc="best")
    fig.savefig(path)
    return path


def plot_payload(path: Path, t: np.ndarray, payload_pose: np.ndarray,
                 payload_tilt: np.ndarray | None, contact: np.ndarray | None,
                 carriers: Sequence[int] = ()) -> Path:
    rows = 3 if contact is not None else 2
    fig, axes = _figure(rows=rows, height=2.4 * rows)
    axes[0].plot(t, payload_pose[:, 2], "k", lw=1.2)
    axes[0].set_ylabel("box height [m]")
    axes[0].set_title("payload")
    top = DROP_TILT
    if payload_tilt is not None:
        axes[1].plot(t, payload_tilt, "k", lw=1.2)
        top = float(np.max(payload_tilt)) if len(payload_tilt) else DROP_TILT
    if top > 0.3 * DROP_TILT:
        axes[1].axhline(DROP_TILT, color="r", ls="--", lw=1.0,
                        label=f"drop tilt {DROP_TILT:g} rad")
        axes[1].legend(fontsize=8, loc="best")
    axes[1].set_ylabel(f"tilt [rad] (drop > {DROP_TILT:g})")
    if contact is not None:
        n = contact.shape[1]
        for i, c in enumerate(_colors(n)):
            if not carriers or i in carriers:
                axes[2].plot(t, contact[:, i], color=c, lw=1.0, label=_label(i, n))
        axes[2].set_ylabel("plate force [N]")
        axes[2].legend(fontsize=8, loc="best", ncol=3)
    axes[-1].set_xlabel("t [s]")
    fig.savefig(path)
    return path


def _thinned(records: Mapping[str, np.ndarray], max_points: int) -> dict[str, np.ndarray]:
    """Every k-th record (and the last) so that at most about ``max_points`` remain."""
    length = len(records["t"])
    if length <= max_points:
        return dict(records)
    keep = np.unique(np.r_[np.arange(0, length, -(-length // max_points)), length - 1])
    return {key: value[keep] for key, value in records.items()
            if np.ndim(value) and len(value) == length}


def write_plots(plot_dir: Path, records: Mapping[str, np.ndarray], *,
                reference_xy: np.ndarray | None = None, v_max: Sequence[float] = (),
                omega_max: Sequence[float] = (), carriers: Sequence[int] = (),
                obstacles: Sequence[Obstacle] = (),
                collisions: Sequence[Mapping[str, Any]] = (), title: str = "") -> list[Path]:
    """Write every figure for ``records`` (keys as in trajectory.npz) into ``plot_dir``;
    ``collisions`` as in ``metrics.json["collisions"]``."""
    plot_dir = Path(plot_dir)
    plot_dir.mkdir(parents=True, exist_ok=True)
    records = _thinned(records, MAX_PLOT_POINTS)
    t, pose, target = records["t"], records["pose"], records["target"]
    paths = [
        plot_xy(plot_dir / "xy.png", t, pose, target, reference_xy, title, obstacles,
                collisions),
        plot_errors(plot_dir / "errors.png", t, pose, target),
        plot_velocities(plot_dir / "velocities.png", t, records["vel"], records["cmd"],
                        v_max, omega_max),
    ]
    if "payload_pose" in records:
        paths.append(plot_payload(plot_dir / "payload.png", t, records["payload_pose"],
                                  records.get("payload_tilt"), records.get("payload_contact"),
                                  carriers))
    return paths
