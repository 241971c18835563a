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
"""

from __future__ import annotations

import math
import queue
import threading
from pathlib import Path

import imageio_ffmpeg
import mujoco
import numpy as np

from formation_mj.physics.simulator import Simulator
from formation_mj.physics.scene import build_scene, robot_prefix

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
    """

    def __init__(self, sim: Simulator, width: int = 640, height: int = 480,
                 distance: float | None = None, *, offsamples: int = OFFSAMPLES,
                 shadows: bool = False, reflections: bool = False):
        self.sim = sim
        model = getattr(sim, "model", None)
        if model is not None:
            self.model, self.data, self._pose_robots = model, sim.data, False
        else:
            scene = build_scene(sim.placements, sim.conditions)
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
        self.camera.elevation = -40.0
        self._fixed_distance = distance
        self._flags = {mujoco.mjtRndFlag.mjRND_SHADOW: int(shadows),
                       mujoco.mjtRndFlag.mjRND_REFLECTION: int(reflections)}
        self.width, self.height = width, height

    def _pose_kinematic_robots(self) -> None:
        poses = self.sim.robot_poses()
        qpos = self.data.qpos
        for adr, (x, y, theta) in zip(self._qpos_adr, poses):
            qpos[adr:adr + 7] = [x, y, 0.0, np.cos(theta / 2), 0.0, 0.0, np.sin(theta / 2)]
        mujoco.mj_kinematics(self.model, self.data)

    def update_scene(self) -> None:
        """Point the camera at the formation and copy the current state into the scene."""
        if self._pose_robots:
            self._pose_kinematic_robots()
        xy = self.sim.robot_poses()[:, :2]
        centre = xy.mean(axis=0)
        spread = float(np.max(np.linalg.norm(xy - centre, axis=1))) if len(xy) > 1 else 0.0
        self.camera.lookat[:] = [centre[0], centre[1], 0.1]
        self.camera.distance = self._fixed_distance or max(1.2, 3.5 * spread + 0.8)
        self.renderer.update_scene(self.data, camera=self.camera)
        flags = self.renderer.scene.flags
        for flag, value in self._flags.items():
            flags[flag] = value

    def render(self) -> np.ndarray:
        """The current frame, in a new array (a frame queued for the encoder is never
        overwritten by the next)."""
        self.update_scene()
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()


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


class VideoWriter:
    """Writes an mp4 of a run: call ``capture()`` after every control step; it grabs a frame
    whenever simulation time has reached the next frame time (``fps`` frames per simulated
    second), so the video plays in real time.

    The frames go to ffmpeg (imageio-ffmpeg's child process, started by the first frame,
    in a process group of its own so that a Ctrl-C reaches only the run) under a temporary
    name beside ``path`` (``.<stem>.partial.mp4``: ffmpeg takes the container from the
    extension); `close` encodes the queued frames, finishes the file, waits for ffmpeg to
    exit and renames the file to ``path``, so a reader never sees a half-written ``path``.
    `discard` drops the queued frames, stops ffmpeg and removes the temporary file. As a
    context manager it closes on success and discards on an error. Either way no writer
    thread and no ffmpeg is left.

    Args:
        sim, path, fps, width, height: what to film, where, how often, how big.
        offsamples, shadows, reflections: see `FrameRenderer`.
        preset, crf, pix_fmt: libx264's speed preset, constant rate factor (lower is
            sharper and bigger) and output pixel format.
        pipelined: pipe frames to ffmpeg from a writer thread (up to `QUEUE_FRAMES` frames
            behind; `PIPELINED`, see the module docstring); False writes each frame into
            ffmpeg's pipe before `capture` returns (the serial path).
    """

    def __init__(self, sim: Simulator, path: str | Path, fps: int = 30, width: int = 640,
                 height: int = 480, *, offsamples: int = OFFSAMPLES, shadows: bool = False,
                 reflections: bool = False, preset: str = X264_PRESET, crf: int = X264_CRF,
                 pix_fmt: str = PIX_FMT, pipelined: bool = PIPELINED):
        self.sim = sim
        self.path = Path(path)
        self.partial = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.fps = fps
        self.frames = 0
        self._ffmpeg = None  # started by the first frame: an empty video never runs ffmpeg
        self._encoder: _EncoderThread | None = None
        self._encoding = dict(size=(width, height), fps=fps, preset=preset, crf=crf,
                              pix_fmt=pix_fmt, pipelined=pipelined)
        self._frame_renderer = FrameRenderer(sim, width, height, offsamples=offsamples,
                                             shadows=shadows, reflections=reflections)
        self._open = True

    def _start(self, size, fps, preset, crf, pix_fmt, pipelined) -> None:
        # macro_block_size 16: a size not divisible by 16 is scaled up, as players want
        ffmpeg = imageio_ffmpeg.write_frames(
            str(self.partial), size, fps=fps, codec="libx264", pix_fmt_out=pix_fmt,
            quality=None, macro_block_size=16,
            output_params=["-preset", preset, "-crf", str(crf)])
        ffmpeg.send(None)  # runs ffmpeg
        self._ffmpeg = ffmpeg
        if pipelined:
            self._encoder = _EncoderThread(ffmpeg.send)

    def capture(self) -> bool:
        """Append a frame if one is due; returns whether it did."""
        if self.sim.time + 1e-9 < self.frames / self.fps:
            return False
        frame = self._frame_renderer.render()
        if self._ffmpeg is None:
            self._start(**self._encoding)
        if self._encoder is not None:
            self._encoder.put(frame)
        else:
            self._ffmpeg.send(frame)
        self.frames += 1
        return True

    def _stop(self, drop: bool = False) -> None:
        if not self._open:
            return
        self._open = False
        try:
            try:
                if self._encoder is not None:
                    self._encoder.finish(drop=drop)
            finally:
                ffmpeg, self._ffmpeg = self._ffmpeg, None
                if ffmpeg is not None:
                    ffmpeg.close()  # closes ffmpeg's stdin and waits for it to exit
        finally:
            self._frame_renderer.close()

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
        except BaseException:
            self.partial.unlink(missing_ok=True)
            raise
        self.partial.replace(self.path)
        return self.frames

    def discard(self) -> None:
        """Drop the queued frames, stop ffmpeg and remove the unfinished file."""
        try:
            self._stop(drop=True)
        finally:
            self.partial.unlink(missing_ok=True)

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()
