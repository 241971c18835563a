"""Off-screen rendering of runs: RGB frames from a camera that follows the formation, and
mp4 videos written with imageio-ffmpeg, encoded while the run goes on.

Works on a machine without a display: ``MUJOCO_GL=egl`` (Mesa llvmpipe is enough; importing
`formation_mj` sets it when no display is found and it is unset) or ``MUJOCO_GL=osmesa``.
A kinematic run is rendered in the same MuJoCo scene, its robots posed from the run.

The settings are the fastest that still look right, measured on the demo scene at 640x480
through llvmpipe on a 2-core machine (``benchmarks/video_speed.py`` prints the breakdown):

- **no multisampling** (`OFFSAMPLES` = 0 instead of MuJoCo's 4): 4 samples double the
  render time; without them edges are stepped by a pixel, the robots, the box and the
  floor's checker are as clear;
- **shadows and reflections off**: the scene's light casts no shadow and the floor reflects
  nothing, so the flags cost nothing here, but a model with either would pay most of its
  frame time for them through llvmpipe;
- **x264 preset** `X264_PRESET` at ``crf`` `X264_CRF`, ``yuv420p`` (what every player
  plays): a third of the encoder CPU of the old ``medium`` at crf 15, and decoded frames
  as close to the rendered ones (mean error 0.8 grey levels for both); the files are
  bigger (about 2.5 kB a frame, 5 MB for the demo's minute);
- **pipelined encoding** (`PIPELINED`): ffmpeg is a process of its own that reads the
  pipe in one thread and encodes in others, so it encodes frame k while the caller
  simulates and renders frame k+1 in any case; what the caller still waits for is the
  pipe copy (1.4-2.5 ms a frame, more when ffmpeg lags). `VideoWriter` hands the frames
  to a writer thread through a bounded queue, so that wait overlaps the next frame too.
  The gain is small, as that bound says: on a 2-core machine, in runs of five interleaved
  rounds, the median was 1.04x and 1.11x the serial path's frames/s (single rounds
  0.8-1.2x), and 0.8x while other jobs kept both cores busy (one more thread preempts
  llvmpipe's rasterizer threads, which wait for each other); it grows with cores to
  spare and with a slower encoder. ``pipelined=False`` is the serial path. Rendering
  stays on the caller's thread: it owns the GL context.

For comparison videos (`formation_mj.rl.side_by_side`) the renderer also has an
**overview**: a `CameraView` fixed on the world (`overview_view` frames a set of world
points — the reference path and the formation around it — seen steeply from above, so the
floor moves under nothing and the formation visibly travels), the payload box drawn
semi-transparent (``payload_alpha``: in the rendered scene only, the model is untouched)
so that the robots under it stay visible, **decorations** (`Polyline`, `Markers`: MuJoCo
user geoms added to the scene after ``update_scene``, e.g. the reference path and the
target places) and **text** on the frame (`draw_text`, Pillow — a requirement of
matplotlib — drawing into the RGB array: ``mjr_overlay`` would need the
``mujoco.Renderer``'s private GL context and its own render/read-back sequence). `Mp4Writer`
is the encoder of `VideoWriter` on its own, for frames made by the caller.
"""

from __future__ import annotations

import functools
import math
import queue
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import imageio_ffmpeg
import mujoco
import numpy as np

from formation_mj.errors import as_disk_full
from formation_mj.physics.scene import PAYLOAD_PREFIX, build_scene, robot_prefix
from formation_mj.physics.simulator import Simulator

OFFSAMPLES = 0
X264_PRESET = "ultrafast"
X264_CRF = 20
PIX_FMT = "yuv420p"
PIPELINED = True
# Frames waiting for the encoder (0.9 MB each at 640x480): enough to ride out ffmpeg's
# bursts, few enough that memory stays flat and a stop waits for little.
QUEUE_FRAMES = 8
ENCODER_THREAD = "formation_mj-video-encoder"  # the writer thread's name (tests look for it)


def frames_due(n_steps: int, dt: float, fps: float) -> int:
    """How many frames `VideoWriter.capture` takes over a run of ``n_steps`` steps of
    ``dt`` when called after every step (the total a progress bar announces): one at each
    step that reaches the next frame time j/fps, the first after step 1, so the frames at
    0, 1/fps, ... up to the last time reached; at most one a step."""
    if n_steps <= 0:
        return 0
    return min(n_steps, math.floor(n_steps * dt * fps + 1e-6) + 1)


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


@functools.lru_cache(maxsize=8)
def _font(size: int, bold: bool):
    """DejaVu Sans (shipped with matplotlib) at ``size`` px; Pillow's own font otherwise."""
    import matplotlib
    from PIL import ImageFont

    name = "DejaVuSans-Bold.ttf" if bold else "DejaVuSans.ttf"
    try:
        return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / name), size)
    except OSError:
        return ImageFont.load_default(size)


def draw_text(frame: np.ndarray, lines: Sequence[str], origin: tuple[int, int] = (10, 8), *,
              size: int = 18, color: tuple = (255, 255, 255), bold_first: bool = True,
              background: tuple = (0, 0, 0, 150), padding: int = 6,
              colors: Sequence[tuple] | None = None) -> np.ndarray:
    """Write ``lines`` (top to bottom, the first in bold when ``bold_first``; each in
    ``color``, or in its own of ``colors``) into the RGB
    ``frame`` ([H, W, 3] uint8, changed in place and returned) at pixel ``origin`` (x, y of
    the top-left corner), on a translucent ``background`` box (RGBA; alpha 0 for none) so
    that the text reads on any floor. Only the box's pixels go through Pillow (about a
    millisecond for a few lines)."""
    from PIL import Image, ImageDraw

    lines = [str(line) for line in lines]
    if not lines:
        return frame
    fonts = [_font(size, bold_first and i == 0) for i in range(len(lines))]
    step = int(round(size * 1.3))
    width = max(int(math.ceil(f.getlength(line))) for f, line in zip(fonts, lines))
    x0, y0 = int(origin[0]), int(origin[1])
    x1 = min(frame.shape[1], x0 + width + 2 * padding)
    y1 = min(frame.shape[0], y0 + step * len(lines) + 2 * padding)
    if x1 <= x0 or y1 <= y0:
        return frame
    region = frame[y0:y1, x0:x1]
    alpha = background[3] / 255.0 if len(background) == 4 else 1.0
    if alpha > 0:
        region[:] = (region * (1.0 - alpha) + np.asarray(background[:3]) * alpha).astype(np.uint8)
    image = Image.fromarray(np.ascontiguousarray(region))
    draw = ImageDraw.Draw(image)
    for i, (line, font) in enumerate(zip(lines, fonts)):
        fill = tuple(colors[i]) if colors is not None and i < len(colors) else tuple(color)
        draw.text((padding, padding + i * step), line, fill=fill, font=font)
    region[:] = np.asarray(image)
    return frame


PAYLOAD_ALPHA = 0.35  # the box as a run's video draws it: the robots under it stay visible
# what the videos draw beside the robots, in Markers' and Polyline's default colours
LEGEND = "red discs: each robot's target place; blue line: the reference path"


def conditions_caption(conditions, payload: bool = False) -> str:
    """A video's line for the physical conditions `formation_mj.physics.conditions.Conditions`,
    e.g. "μ = 0.05, battery 100 %" (", box 3 kg" with ``payload``)."""
    text = f"μ = {conditions.floor_friction:g}, battery {100 * conditions.voltage_scale:.0f} %"
    return text + (f", box {conditions.payload_mass:g} kg" if payload else "")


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


class _EncoderThread:
    """Feeds frames to ffmpeg's stdin from a thread of its own, through a bounded queue.

    The pipe write blocks while ffmpeg is busy; here it blocks only this thread (a pipe
    write releases the GIL), so the caller renders the next frame meanwhile, and the bound
    keeps memory flat when ffmpeg is the slower side. An error of ffmpeg is kept, raised by
    the next `put` or by `finish`, and the queue is still drained, so the caller never
    waits on a full queue that nobody empties.
    """

    def __init__(self, send, size: int = QUEUE_FRAMES):
        self._send = send
        self._queue: queue.Queue = queue.Queue(maxsize=size)
        self._dropping = False  # set by `finish(drop=True)`: what is queued is not encoded
        self.error: BaseException | None = None
        # daemon: an interpreter that exits without closing the writer must not hang here
        self._thread = threading.Thread(target=self._work, name=ENCODER_THREAD, daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while True:
            frame = self._queue.get()
            if frame is None:
                return
            if self.error is not None or self._dropping:
                continue
            try:
                self._send(frame)
            except BaseException as err:  # handed to the caller's thread
                self.error = err

    def put(self, frame: np.ndarray) -> None:
        if self.error is not None:
            raise self.error
        self._queue.put(frame)

    def finish(self, drop: bool = False) -> None:
        """Encode what is queued (or drop it), then end the thread; raises a kept error
        unless dropping."""
        self._dropping = self._dropping or drop
        self._queue.put(None)
        self._thread.join()
        if self.error is not None and not drop:
            raise self.error


class _CloseOrDiscard:
    """As a context manager: ``close()`` (the video kept) when the block ends normally,
    ``discard()`` (nothing left behind) when it raises."""

    close: Callable[[], Any]  # the subclass's
    discard: Callable[[], Any]

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()


class Mp4Writer(_CloseOrDiscard):
    """Writes the frames it is given (``uint8 [height, width, 3]``, all of ``size`` = (width,
    height)) to an mp4 played at ``fps``: the encoder of `VideoWriter`, for callers that
    make their own frames (e.g. two renders side by side).

    The frames go to ffmpeg (imageio-ffmpeg's child process, started by the first frame,
    in a process group of its own so that a Ctrl-C reaches only the run) under a temporary
    name beside ``path`` (``.<stem>.partial.mp4``: ffmpeg takes the container from the
    extension); `close` encodes the queued frames, finishes the file, waits for ffmpeg to
    exit and renames the file to ``path``, so a reader never sees a half-written ``path``.
    `discard` drops the queued frames, stops ffmpeg and removes the temporary file. As a
    context manager it closes on success and discards on an error. Either way no writer
    thread and no ffmpeg is left.

    Args:
        path, size, fps: where, how big (width, height), how many frames a second.
        preset, crf, pix_fmt: libx264's speed preset, constant rate factor (lower is
            sharper and bigger) and output pixel format.
        pipelined: pipe frames to ffmpeg from a writer thread (up to `QUEUE_FRAMES` frames
            behind; `PIPELINED`, see the module docstring); False writes each frame into
            ffmpeg's pipe before `write` returns (the serial path).
    """

    def __init__(self, path: str | Path, size: tuple[int, int], fps: float = 30, *,
                 preset: str = X264_PRESET, crf: int = X264_CRF, pix_fmt: str = PIX_FMT,
                 pipelined: bool = PIPELINED):
        self.path = Path(path)
        self.partial = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.size = (int(size[0]), int(size[1]))
        self.fps = fps
        self.frames = 0
        # started by the first frame: an empty video never runs ffmpeg (imageio-ffmpeg's writer)
        self._ffmpeg: Any = None
        self._encoder: _EncoderThread | None = None
        self._encoding = dict(preset=preset, crf=crf, pix_fmt=pix_fmt, pipelined=pipelined)
        self._open = True

    def _start(self, preset, crf, pix_fmt, pipelined) -> None:
        self.partial.parent.mkdir(parents=True, exist_ok=True)  # as a file's writer would
        # macro_block_size 16: a size not divisible by 16 is scaled up, as players want
        ffmpeg = imageio_ffmpeg.write_frames(
            str(self.partial), self.size, fps=self.fps, codec="libx264", pix_fmt_out=pix_fmt,
            quality=None, macro_block_size=16, ffmpeg_log_level="fatal",
            output_params=["-preset", preset, "-crf", str(crf)])
        ffmpeg.send(None)  # runs ffmpeg
        self._ffmpeg = ffmpeg
        if pipelined:
            self._encoder = _EncoderThread(ffmpeg.send)

    def write(self, frame: np.ndarray) -> None:
        """Append ``frame`` (not to be changed afterwards: it may wait in the queue)."""
        if not self._open:
            raise RuntimeError(f"{self.path}: the video is already closed")
        if frame.shape != (self.size[1], self.size[0], 3) or frame.dtype != np.uint8:
            raise ValueError(f"expected a uint8 frame of shape {(self.size[1], self.size[0], 3)}, "
                             f"got {frame.dtype} {frame.shape}")
        try:
            if self._ffmpeg is None:
                self._start(**self._encoding)
            if self._encoder is not None:
                self._encoder.put(frame)
            else:
                self._ffmpeg.send(frame)
        except (OSError, RuntimeError) as err:
            raise self._failure(err) from err
        self.frames += 1

    def _failure(self, err: BaseException) -> BaseException:
        """ffmpeg's failure (it leaves the writer a broken pipe or a non-zero exit), named
        as a full disk where it is one (`formation_mj.errors.as_disk_full`)."""
        return as_disk_full(err, self.path)

    def _stop(self, drop: bool = False) -> None:
        if not self._open:
            return
        self._open = False
        try:
            if self._encoder is not None:
                self._encoder.finish(drop=drop)
        finally:
            ffmpeg, self._ffmpeg = self._ffmpeg, None
            if ffmpeg is not None:
                ffmpeg.close()  # closes ffmpeg's stdin and waits for it to exit

    def close(self) -> int:
        """Finish the file and put it at ``path``; returns the number of frames written.
        With no frame there is no valid video: nothing is left and 0 is returned."""
        if not self._open:
            return self.frames
        if self.frames == 0:
            self.discard()
            return 0
        try:
            self._stop()
        except BaseException as err:
            failure = self._failure(err) if isinstance(err, (OSError, RuntimeError)) else err
            self.partial.unlink(missing_ok=True)
            if failure is err:
                raise
            raise failure from err
        self.partial.replace(self.path)
        return self.frames

    def discard(self) -> None:
        """Drop the queued frames, stop ffmpeg and remove the unfinished file."""
        try:
            self._stop(drop=True)
        finally:
            self.partial.unlink(missing_ok=True)



class VideoWriter(_CloseOrDiscard):
    """Writes an mp4 of a run: call ``capture()`` after every control step; it grabs a frame
    whenever simulation time has reached the next frame time (``fps`` frames per simulated
    second), so the video plays in real time.

    The frames are `FrameRenderer`'s and go through an `Mp4Writer` (atomic: the file is
    written under a temporary name ``partial`` and renamed by `close`; `discard` leaves
    nothing; as a context manager it closes on success and discards on an error; either
    way no writer thread and no ffmpeg is left).

    Args:
        sim, path, fps, width, height: what to film, where, how often, how big.
        offsamples, shadows, reflections: see `FrameRenderer` (a world with a payload is
            filmed from higher, −65°, with the box at `PAYLOAD_ALPHA`: every carrier shows).
        preset, crf, pix_fmt, pipelined: see `Mp4Writer`.
        overlay: called for every frame; the lines it returns are written on it (the
            run's name, its time, its conditions).
        decorations: drawn in every frame (`Polyline`, `Markers`: e.g. the reference path);
            `mark` adds those of the next frames (e.g. the targets now).
        footer: a line written small at the bottom of every frame (e.g. `LEGEND`).
    """

    def __init__(self, sim: Simulator, path: str | Path, fps: int = 30, width: int = 640,
                 height: int = 480, *, offsamples: int = OFFSAMPLES, shadows: bool = False,
                 reflections: bool = False, preset: str = X264_PRESET, crf: int = X264_CRF,
                 pix_fmt: str = PIX_FMT, pipelined: bool = PIPELINED,
                 overlay: Callable[[], Sequence[str]] | None = None, decorations: Sequence = (),
                 footer: str | None = None):
        self.sim = sim
        self._footer = footer
        self._decorations = list(decorations)
        self._marks: list = []
        self.fps = fps
        self._mp4 = Mp4Writer(path, (width, height), fps, preset=preset, crf=crf,
                              pix_fmt=pix_fmt, pipelined=pipelined)
        self.path, self.partial = self._mp4.path, self._mp4.partial
        # with a box: seen from higher and drawn translucent, so that every carrier shows
        carrying = getattr(sim, "payload_pose", lambda: None)() is not None
        self._frame_renderer = FrameRenderer(sim, width, height, offsamples=offsamples,
                                             shadows=shadows, reflections=reflections,
                                             payload_alpha=PAYLOAD_ALPHA if carrying else None,
                                             elevation=-65.0 if carrying else -40.0)
        self._overlay = overlay
        self._notes: list[str] = []
        self._open = True

    @property
    def frames(self) -> int:
        return self._mp4.frames

    def due(self) -> bool:
        """Whether the simulator's time has reached the next frame."""
        return self.sim.time + 1e-9 >= self.frames / self.fps

    def capture(self) -> bool:
        """Append a frame if one is due; returns whether it did."""
        if not self.due():
            return False
        frame = self._frame_renderer.render(self._decorations + self._marks)
        lines = list(self._overlay()) if self._overlay is not None else []
        if lines or self._notes:
            draw_text(frame, lines + self._notes)
        if self._footer:
            draw_text(frame, [self._footer], (10, frame.shape[0] - 30), size=14, bold_first=False)
        self._mp4.write(frame)
        return True

    def note(self, lines: Sequence[str]) -> None:
        """Lines written on the next frames (after the overlay's), e.g. the place error now."""
        self._notes = list(lines)

    def mark(self, decorations: Sequence) -> None:
        """Decorations drawn in the next frames (beside the fixed ones), e.g. the targets now."""
        self._marks = list(decorations)

    def _finish(self, close: bool) -> int:
        if not self._open:
            return self.frames
        self._open = False
        try:
            if close:
                return self._mp4.close()
            self._mp4.discard()
            return 0
        finally:
            self._frame_renderer.close()

    def close(self) -> int:
        """Finish the file and put it at ``path``; returns the number of frames written.
        With no frame there is no valid video: nothing is left and 0 is returned."""
        return self._finish(close=True)

    def discard(self) -> None:
        """Drop the queued frames, stop ffmpeg and remove the unfinished file."""
        self._finish(close=False)

