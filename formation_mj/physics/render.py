"""Off-screen rendering of a simulator's state: RGB frames from MuJoCo's renderer.

Works on a machine without a display: ``MUJOCO_GL=egl`` (Mesa llvmpipe is enough; importing
`formation_mj` sets it when no display is found and it is unset) or ``MUJOCO_GL=osmesa``.
A kinematic run is drawn in the same MuJoCo scene, its robots posed from the run.

`FrameRenderer` renders frames with the settings that are fastest and still look right
through a software rasterizer (`OFFSAMPLES`: no multisampling; shadows and reflections off;
docs/rendering.md gives the measurements). The camera follows the formation, or is a
`CameraView` fixed on the world (`overview_view` frames a set of world points steeply from
above, as the side-by-side videos want); the payload box can be drawn semi-transparent
(``payload_alpha``: in the rendered scene only, the model is untouched). **Decorations**
(`Polyline`, `Markers`) are MuJoCo user geoms added to the scene after ``update_scene``,
e.g. the reference path and the target places.

Encoding frames into videos and writing text on them is `formation_mj.media`'s job.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from formation_mj.physics.scene import PAYLOAD_PREFIX, build_scene, robot_prefix
from formation_mj.physics.simulator import Simulator

OFFSAMPLES = 0


@dataclass(frozen=True)
class CameraView:
    """A camera fixed on the world: MuJoCo's free camera looking at ``lookat`` [m] from
    ``distance`` [m], turned ``azimuth`` [deg] about z and tilted ``elevation`` [deg]
    (negative: looking down; -90 straight down)."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float = 90.0
    elevation: float = -65.0


def _camera_axes(azimuth: float, elevation: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) unit vectors of MuJoCo's free camera."""
    az, el = np.radians(azimuth), np.radians(elevation)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.array([np.sin(az), -np.cos(az), 0.0])
    return forward, right, np.cross(right, forward)


def overview_view(points, width: int, height: int, fovy: float = 45.0, *,
                  elevation: float = -65.0, heading: Sequence[float] | None = None,
                  margin: float = 1.08) -> CameraView:
    """A fixed camera that keeps every world point of ``points`` ([K, 2] or [K, 3]) in a
    ``width`` x ``height`` picture of vertical field of view ``fovy`` [deg] (the model's
    ``vis.global_.fovy``), looking down at ``elevation`` [deg].

    The points' main direction (their principal axis in the plane) runs across the
    picture, the wider side of a landscape frame; ``heading`` (a planar vector, e.g. the
    leader's velocity at the start) picks which way, so that motion along it goes left to
    right. The distance is the smallest at which every point projects inside the
    picture, times ``margin``.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] not in (2, 3) or len(pts) == 0:
        raise ValueError(f"points must be [K, 2] or [K, 3], got shape {pts.shape}")
    if pts.shape[1] == 2:
        pts = np.column_stack([pts, np.zeros(len(pts))])
    xy = pts[:, :2] - pts[:, :2].mean(axis=0)
    if len(pts) > 1 and np.ptp(xy, axis=0).max() > 1e-9:
        direction = np.linalg.eigh(xy.T @ xy)[1][:, -1]  # principal axis
    else:
        direction = np.array([1.0, 0.0])
    if heading is not None and float(np.dot(direction, np.asarray(heading, float)[:2])) < 0:
        direction = -direction
    azimuth = math.degrees(math.atan2(direction[1], direction[0])) + 90.0
    forward, right, up = _camera_axes(azimuth, elevation)
    # centre the points in the picture: the middle of their extent along right and up
    u, w = pts @ right, pts @ up
    centre = pts.mean(axis=0)
    centre += right * ((u.max() + u.min()) / 2 - centre @ right)
    centre += up * ((w.max() + w.min()) / 2 - centre @ up)
    # a point at offset q from the look-at point projects to (q.right, q.up) / (D + q.forward)
    q = pts - centre
    tan_y = math.tan(math.radians(fovy) / 2)
    tan_x = tan_y * width / height
    need = np.maximum(np.abs(q @ right) / tan_x, np.abs(q @ up) / tan_y) - q @ forward
    distance = max(float(need.max()) * margin, 0.5)
    cx, cy, cz = (float(c) for c in centre)
    return CameraView((cx, cy, cz), distance, azimuth, elevation)


def _rgba(rgba) -> np.ndarray:
    out = np.asarray(rgba, dtype=np.float32).reshape(-1)
    if out.shape != (4,):
        raise ValueError(f"rgba must be 4 numbers, got {rgba!r}")
    return out


def _room_left(scene: mujoco.MjvScene, n: int) -> None:
    if scene.ngeom + n > scene.maxgeom:
        raise RuntimeError(f"the scene has room for {scene.maxgeom - scene.ngeom} more geoms, "
                           f"{n} were to be added")


@dataclass(frozen=True)
class Polyline:
    """A path drawn as thin capsules between consecutive ``points`` ([K, 2] on the floor at
    height ``z``, or [K, 3]); ``radius`` [m] — or, with ``line_width`` [pixels], as lines,
    which cost far less per frame on a software renderer (a run's video draws its whole path
    so). Drawn for the picture only (MuJoCo user geoms, no physics)."""

    points: np.ndarray
    radius: float = 0.008
    rgba: tuple = (0.10, 0.45, 1.0, 1.0)
    z: float = 0.004
    line_width: float | None = None

    def add_to(self, scene: mujoco.MjvScene) -> None:
        pts = np.asarray(self.points, dtype=float)
        if pts.shape[1] == 2:
            pts = np.column_stack([pts, np.full(len(pts), self.z)])
        n = len(pts) - 1
        if n < 1:
            return
        _room_left(scene, n)
        rgba, size, mat = _rgba(self.rgba), np.zeros(3), np.eye(3).reshape(-1)
        kind = mujoco.mjtGeom.mjGEOM_CAPSULE if self.line_width is None else mujoco.mjtGeom.mjGEOM_LINE
        width = self.radius if self.line_width is None else self.line_width
        for a, b in zip(pts[:-1], pts[1:]):
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(geom, kind, size, a, mat, rgba)
            mujoco.mjv_connector(geom, kind, width, a, b)
            scene.ngeom += 1


@dataclass(frozen=True)
class Markers:
    """Flat discs of ``radius`` [m] on the floor at ``points`` ([M, 2]; [M, 3] sets each
    height), e.g. the formation's target places; user geoms, no physics."""

    points: np.ndarray
    radius: float = 0.035
    rgba: tuple = (1.0, 0.15, 0.1, 1.0)
    z: float = 0.006
    thickness: float = 0.003

    def add_to(self, scene: mujoco.MjvScene) -> None:
        pts = np.asarray(self.points, dtype=float).reshape(-1, np.shape(self.points)[-1])
        if pts.shape[1] == 2:
            pts = np.column_stack([pts, np.full(len(pts), self.z)])
        _room_left(scene, len(pts))
        rgba, mat = _rgba(self.rgba), np.eye(3).reshape(-1)
        size = np.array([self.radius, self.thickness, 0.0])
        for p in pts:
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_CYLINDER, size, p,
                                mat, rgba)
            scene.ngeom += 1


PAYLOAD_ALPHA = 0.35  # the box as a run's video draws it: the robots under it stay visible


class FrameRenderer:
    """Renders ``uint8 [height, width, 3]`` frames of a simulator's current state.

    Rendering only reads the simulator (`mujoco.Renderer.update_scene` copies geometry out
    of ``data``; the model's visual options it uses play no part in the physics), so a run
    with frames is bit for bit the run without.

    Args:
        sim: any `Simulator`; a `MujocoSimulator` is drawn from its own model and data, other
            backends in a scene built from their robot placements.
        width, height: image size in pixels.
        distance: camera distance [m]; default scales with the formation's spread.
        offsamples: multisampling of the off-screen buffer (MuJoCo's default is 4; the
            module docstring says why `OFFSAMPLES`). It is fixed when the GL context is
            made, so it is set on the model only for that moment and then restored.
        shadows, reflections: MuJoCo's render flags (off: see the module docstring).
        view: a `CameraView` fixed on the world (e.g. `overview_view`); None (default)
            follows the formation as before: looking at the robots' centroid, 40 deg
            down, at a distance that scales with their spread.
        payload_alpha: opacity of the payload box in the picture (e.g. 0.3 lets a camera
            from above see the robots under it); None draws it as the model says. Only
            the rendered scene changes, never the model.
        elevation: [deg] of the camera that follows the formation (−40 by default).
    """

    def __init__(self, sim: Simulator, width: int = 640, height: int = 480,
                 distance: float | None = None, *, offsamples: int = OFFSAMPLES,
                 shadows: bool = False, reflections: bool = False,
                 view: CameraView | None = None, payload_alpha: float | None = None,
                 elevation: float = -40.0):
        self.sim = sim
        model = getattr(sim, "model", None)
        if model is not None:
            # a simulator with a MuJoCo model has its data (MujocoSimulator)
            self.model, self.data, self._pose_robots = model, sim.data, False  # type: ignore[attr-defined]
        else:
            scene = build_scene(sim.placements, sim.conditions, obstacles=getattr(sim, "obstacles", ()))
            self.model = scene.model
            self.data = mujoco.MjData(self.model)
            self._pose_robots = True
            self._qpos_adr = [self.model.joint(f"{robot_prefix(i)}root").qposadr[0]
                              for i in range(sim.n_robots)]
        self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, width)
        self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, height)
        quality = self.model.vis.quality
        previous = quality.offsamples
        quality.offsamples = offsamples
        try:
            self.renderer = mujoco.Renderer(self.model, height=height, width=width)
        finally:
            quality.offsamples = previous  # other renderers of this model get its own value
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.azimuth = 120.0
        self.camera.elevation = elevation
        self._fixed_distance = distance
        self.view = view
        if view is not None:
            self.camera.lookat[:] = view.lookat
            self.camera.distance = view.distance
            self.camera.azimuth = view.azimuth
            self.camera.elevation = view.elevation
        if payload_alpha is not None and not 0.0 <= payload_alpha <= 1.0:
            raise ValueError(f"payload_alpha must be in [0, 1], got {payload_alpha}")
        self._payload_alpha = payload_alpha
        self._payload_geoms = _payload_geom_ids(self.model) if payload_alpha is not None else set()
        self._flags = {mujoco.mjtRndFlag.mjRND_SHADOW: int(shadows),
                       mujoco.mjtRndFlag.mjRND_REFLECTION: int(reflections)}
        self.width, self.height = width, height

    def _pose_kinematic_robots(self) -> None:
        poses = self.sim.robot_poses()
        qpos = self.data.qpos
        for adr, (x, y, theta) in zip(self._qpos_adr, poses):
            qpos[adr:adr + 7] = [x, y, 0.0, np.cos(theta / 2), 0.0, 0.0, np.sin(theta / 2)]
        mujoco.mj_kinematics(self.model, self.data)

    def update_scene(self, decorations: Sequence = ()) -> None:
        """Point the camera (at the formation, unless the view is fixed), copy the current
        state into the scene, then add the ``decorations`` (objects with
        ``add_to(scene)``: `Polyline`, `Markers`)."""
        if self._pose_robots:
            self._pose_kinematic_robots()
        if self.view is None:
            xy = self.sim.robot_poses()[:, :2]
            centre = xy.mean(axis=0)
            spread = float(np.max(np.linalg.norm(xy - centre, axis=1))) if len(xy) > 1 else 0.0
            self.camera.lookat[:] = [centre[0], centre[1], 0.1]
            self.camera.distance = self._fixed_distance or max(1.2, 3.5 * spread + 0.8)
        self.renderer.update_scene(self.data, camera=self.camera)
        scene = self.renderer.scene
        flags = scene.flags
        for flag, value in self._flags.items():
            flags[flag] = value
        if self._payload_geoms:
            geom_type = mujoco.mjtObj.mjOBJ_GEOM
            for i in range(scene.ngeom):
                geom = scene.geoms[i]
                if geom.objtype == geom_type and geom.objid in self._payload_geoms:
                    geom.rgba[3] = self._payload_alpha
        for decoration in decorations:
            decoration.add_to(scene)

    def render(self, decorations: Sequence = ()) -> np.ndarray:
        """The current frame, in a new array (a frame queued for the encoder is never
        overwritten by the next), with ``decorations`` drawn in the scene (see
        `update_scene`)."""
        self.update_scene(decorations)
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()


def _payload_geom_ids(model: mujoco.MjModel) -> set[int]:
    """Ids of the geoms of the payload's bodies (named ``payload/...`` by the scene
    builder, `formation_mj.physics.scene`)."""
    ids = set()
    for i in range(model.ngeom):
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[i])) or ""
        if body.startswith(PAYLOAD_PREFIX):
            ids.add(i)
    return ids
