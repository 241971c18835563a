"""Videos: frames encoded into mp4 by ffmpeg (imageio-ffmpeg) while a run goes on.

- `Mp4Writer` encodes the frames it is given (e.g. two renders side by side) into an mp4,
  atomically: written under a temporary name and renamed when finished, nothing left when
  discarded.
- `VideoWriter` films a simulator: it grabs a `formation_mj.physics.render.FrameRenderer`
  frame whenever simulated time reaches the next frame time (the video plays in real time),
  writes the overlay's text and a footer on it (`formation_mj.media.overlay`) and hands it
  to an `Mp4Writer`.

The encoding is x264 at `X264_PRESET`/`X264_CRF` in ``yuv420p`` (what every player plays),
**pipelined** (`PIPELINED`): ffmpeg is a process of its own that encodes frame k while the
caller simulates and renders frame k+1, and a writer thread hands it the frames through a
bounded queue, so the pipe copy overlaps the next frame too (docs/rendering.md and
``benchmarks/video_speed.py`` give what each choice costs). Rendering stays on the caller's
thread: it owns the GL context.
"""

from __future__ import annotations

import math
import queue
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import imageio_ffmpeg
import numpy as np

from formation_mj.errors import as_disk_full
from formation_mj.media.overlay import draw_text
from formation_mj.physics.render import OFFSAMPLES, PAYLOAD_ALPHA, FrameRenderer
from formation_mj.physics.simulator import Simulator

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
