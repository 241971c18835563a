"""What a video frame costs (prints figures; asserts nothing about time).

The demo scene (envs/transport_pentagon.toml: five Burgers and a box on MuJoCo, what
``make demo`` films) at 640x480, built the way `formation_mj.pipeline.runner` builds it:

1. per frame: the physics (controller + simulator) between two frames at 30 frames per
   simulated second; `mujoco.Renderer.update_scene`; the render alone (``mjr_render`` up to
   ``mjr_finish``) with multisampling 4/2/0 and shadows, reflections and skybox on or off;
   the pixel read-back (``mjr_readPixels``) and the vertical flip `mujoco.Renderer` does;
2. the encoder: real frames of the demo piped to imageio-ffmpeg's libx264 as fast as it
   takes them, per preset and output pixel format: wall time and ffmpeg's CPU time per
   frame, bytes per frame;
3. end to end (simulate, render, encode, as ``run --video`` does) with the old path
   (multisampling 4, x264 ``medium`` crf 15, serial), the new one
   (`formation_mj.media.video` defaults: pipelined through the writer thread) and the
   new settings written serially (``pipelined=False``), in rounds
   that run all three, in turns, in the same process, so that the machine's load hits
   them alike; reported as frames/s and as ratios per round.

Run: ``MUJOCO_GL=egl .venv/bin/python benchmarks/video_speed.py`` (``--quick`` for less).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

import imageio_ffmpeg
import mujoco
import numpy as np

from formation_mj.control.controllers.base import Observation
from formation_mj.media.video import PIX_FMT, X264_CRF, X264_PRESET, VideoWriter
from formation_mj.physics.render import OFFSAMPLES, FrameRenderer
from formation_mj.pipeline.runner import VIDEO_FPS, VIDEO_SIZE, build
from formation_mj.pipeline.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "envs" / "transport_pentagon.toml"
WIDTH, HEIGHT = VIDEO_SIZE
TARGET_FPS = 60.0
OLD = dict(offsamples=4, preset="medium", crf=15, pipelined=False)  # before issue 8
NEW = dict()  # the defaults of formation_mj.media.video (pipelined)
SERIAL = dict(pipelined=False)  # the new settings, each frame piped before the next
VARIANTS = {"old": OLD, "new": NEW, "serial": SERIAL}
FLAG = mujoco.mjtRndFlag


class Demo:
    """The demo's controller and simulator, advanced one video frame at a time."""

    def __init__(self):
        self.scenario = load_scenario(DEMO)
        self.controller, self.sim = build(self.scenario, "mujoco")
        self.sim.reset()
        self.dt = self.scenario.control_dt
        self.k = 0
        self.frame = 0
        self.controller.reset(self.sim.n_robots, self.dt, self._obs())

    def _obs(self) -> Observation:
        return Observation(self.k * self.dt, self.sim.robot_poses(), self.sim.body_velocities())

    def step(self) -> None:
        out = self.controller.compute(self._obs())
        self.sim.step(np.asarray(out.cmd, dtype=float), "unicycle")
        self.k += 1

    def to_next_frame(self) -> None:
        """Steps until the next frame is due (the rule of `VideoWriter.capture`)."""
        self.frame += 1
        while self.sim.time + 1e-9 < self.frame / VIDEO_FPS:
            self.step()


def _ms(seconds: float) -> str:
    return f"{1e3 * seconds:7.2f} ms"


def per_frame_costs(n: int, n_encode: int) -> list[np.ndarray]:
    demo = Demo()
    for _ in range(30):  # leave the start pose: the robots move, the camera follows
        demo.to_next_frame()
    t = time.perf_counter()
    for _ in range(n):
        demo.to_next_frame()
    physics = (time.perf_counter() - t) / n
    print(f"physics between two frames (controller + simulator, {1 / VIDEO_FPS * 1e3:.1f} "
          f"ms simulated)  {_ms(physics)}")

    frames = []
    for offsamples in (4, 2, 0):
        fr = FrameRenderer(demo.sim, WIDTH, HEIGHT, offsamples=offsamples)
        r = fr.renderer
        fr.render()  # warm-up (shader compilation, texture upload)
        t = time.perf_counter()
        for _ in range(n):
            fr.update_scene()
        update = (time.perf_counter() - t) / n
        if offsamples == 4:
            print(f"Renderer.update_scene (+ camera)                            {_ms(update)}")
        model = demo.sim.model
        castshadow, reflectance = model.light_castshadow.copy(), model.mat_reflectance.copy()
        for label, shadow, reflection, skybox in (
                ("shadows + reflections + skybox", 1, 1, 1),
                ("shadows only                  ", 1, 0, 0),
                ("reflections only              ", 0, 1, 0),
                ("all off (the flags chosen)    ", 0, 0, 0)):
            # the demo's light casts no shadow and its floor reflects nothing (assets/arenas/
            # floor.xml): turn them on in the model (visual fields only) to see their cost
            model.light_castshadow[:] = shadow
            model.mat_reflectance[:] = 0.3 * reflection
            fr.update_scene()
            flags = r.scene.flags
            flags[FLAG.mjRND_SHADOW], flags[FLAG.mjRND_REFLECTION] = shadow, reflection
            flags[FLAG.mjRND_SKYBOX] = skybox
            r._gl_context.make_current()
            times = []
            for _ in range(n):
                t = time.perf_counter()
                mujoco.mjr_render(r._rect, r.scene, r._mjr_context)
                mujoco.mjr_finish()
                times.append(time.perf_counter() - t)
            print(f"render (mjr_render + mjr_finish), offsamples {offsamples}, {label} "
                  f"{_ms(statistics.median(times))}")
        model.light_castshadow[:], model.mat_reflectance[:] = castshadow, reflectance
        buffer = np.empty((HEIGHT, WIDTH, 3), np.uint8)
        t = time.perf_counter()
        for _ in range(n):
            mujoco.mjr_readPixels(buffer, None, r._rect, r._mjr_context)
        readback = (time.perf_counter() - t) / n
        t = time.perf_counter()
        for _ in range(n):
            buffer[:] = np.flipud(buffer)
        flip = (time.perf_counter() - t) / n
        print(f"read-back (mjr_readPixels) {_ms(readback)}, flip {_ms(flip)}, "
              f"offsamples {offsamples}")
        if offsamples == OFFSAMPLES:
            for _ in range(n_encode):  # frames to feed the encoder: the demo moving
                demo.to_next_frame()
                frames.append(fr.render())
        fr.close()
    return frames


def encoder_costs(frames: list[np.ndarray], presets: tuple[str, ...]) -> None:
    print(f"encoder, {len(frames)} demo frames piped as fast as ffmpeg takes them "
          "(wall per frame, ffmpeg's start and finish included; of it the caller blocked "
          "in the pipe write; ffmpeg CPU per frame; size):")
    with tempfile.TemporaryDirectory() as tmp:
        for pix_fmt in ("yuv420p", "yuv444p"):
            for preset in presets:
                for crf in ((15, X264_CRF) if preset == "medium" else (X264_CRF,)):
                    path = os.path.join(tmp, f"{preset}-{pix_fmt}-{crf}.mp4")
                    before = resource.getrusage(resource.RUSAGE_CHILDREN)
                    t = time.perf_counter()
                    gen = imageio_ffmpeg.write_frames(
                        path, (WIDTH, HEIGHT), fps=VIDEO_FPS, codec="libx264",
                        pix_fmt_out=pix_fmt, quality=None,
                        output_params=["-preset", preset, "-crf", str(crf)])
                    gen.send(None)
                    blocked = 0.0
                    for frame in frames:
                        t_write = time.perf_counter()
                        gen.send(frame)
                        blocked += time.perf_counter() - t_write
                    gen.close()
                    wall = (time.perf_counter() - t) / len(frames)
                    after = resource.getrusage(resource.RUSAGE_CHILDREN)
                    cpu = (after.ru_utime + after.ru_stime - before.ru_utime
                           - before.ru_stime) / len(frames)
                    size = os.path.getsize(path) / len(frames) / 1000
                    chosen = "  <- chosen" if (preset, crf, pix_fmt) == (
                        X264_PRESET, X264_CRF, PIX_FMT) else ""
                    print(f"  {preset:>9} crf {crf:2d} {pix_fmt}: wall {_ms(wall)}, pipe "
                          f"write {_ms(blocked / len(frames))}, CPU {_ms(cpu)}, "
                          f"{size:5.1f} kB/frame{chosen}")


def end_to_end(settings: dict, n: int, path: Path) -> float:
    """Frames/s of simulate + render + encode for ``n`` frames, file finished included."""
    demo = Demo()
    t = time.perf_counter()
    with VideoWriter(demo.sim, path, fps=VIDEO_FPS, width=WIDTH, height=HEIGHT,
                     **settings) as writer:
        while writer.frames < n:
            demo.step()
            writer.capture()
    return n / (time.perf_counter() - t)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames and rounds")
    args = parser.parse_args()
    n, n_encode = (20, 60) if args.quick else (60, 150)
    rounds, frames_per_round = (2, 90) if args.quick else (5, 150)
    presets = ("ultrafast", "veryfast", "medium") if args.quick else \
        ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium")
    print(f"demo scene {DEMO.name}, {WIDTH}x{HEIGHT}, {VIDEO_FPS} frames per simulated s, "
          f"{os.cpu_count()} CPU(s), MUJOCO_GL={os.environ.get('MUJOCO_GL')}")
    frames = per_frame_costs(n, n_encode)
    encoder_costs(frames, presets)
    print(f"end to end ({frames_per_round} frames a run; each round runs the three, in an "
          "order that turns round by round): old = offsamples 4, x264 medium crf 15, serial; "
          f"new = offsamples {OFFSAMPLES}, x264 {X264_PRESET} crf {X264_CRF}, pipelined (the "
          "defaults); serial = new without the writer thread")
    fps = {name: [] for name in VARIANTS}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(rounds):
            names = list(VARIANTS)
            for name in names[i % 3:] + names[:i % 3]:  # no variant always first or last
                fps[name].append(end_to_end(VARIANTS[name], frames_per_round,
                                            Path(tmp) / f"{name}{i}.mp4"))
            old, new, serial = (fps[name][-1] for name in VARIANTS)
            print(f"  round {i + 1}: old {old:5.1f} frames/s, new {new:5.1f}, serial "
                  f"{serial:5.1f}; new/old {new / old:.2f}x, new/serial {new / serial:.2f}x")
    median = {name: statistics.median(values) for name, values in fps.items()}
    ratio = statistics.median(n / o for n, o in zip(fps["new"], fps["old"]))
    pipelining = statistics.median(n / s for n, s in zip(fps["new"], fps["serial"]))
    print(f"median: old {median['old']:.1f} frames/s, new {median['new']:.1f} frames/s "
          f"(target >= {TARGET_FPS:.0f} frames/s end to end: "
          f"{'met' if median['new'] >= TARGET_FPS else 'NOT met'}), serial "
          f"{median['serial']:.1f}; new/old {ratio:.2f}x, new/serial {pipelining:.2f}x")


if __name__ == "__main__":
    main()
