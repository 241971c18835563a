"""Off-screen rendering of runs: RGB frames from a camera that follows the formation, and
mp4 videos written with imageio-ffmpeg.

Works on a machine without a display: ``MUJOCO_GL=egl`` (Mesa llvmpipe is enough; importing
`formation_mj` sets it when no display is found and it is unset) or ``MUJOCO_GL=osmesa``. Shadows and reflections are off: through llvmpipe they cost most of
the frame time (about 10 frames/s with them at 640x480, several times more without).
A kinematic run is rendered in the same MuJoCo scene, its robots posed from the run.
"""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import mujoco
import numpy as np

from formation_mj.physics.simulator import Simulator
from formation_mj.physics.scene import build_scene, robot_prefix


class FrameRenderer:
    """Renders ``uint8 [height, width, 3]`` frames of a simulator's current state.

    Args:
        sim: any `Simulator`; a `MujocoSimulator` is drawn from its own model and data, other
            backends in a scene built from their robot placements.
        width, height: image size in pixels.
        distance: camera distance [m]; default scales with the formation's spread.
    """

    def __init__(self, sim: Simulator, width: int = 640, height: int = 480,
                 distance: float | None = None):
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
        self.renderer = mujoco.Renderer(self.model, height=height, width=width)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.azimuth = 120.0
        self.camera.elevation = -40.0
        self._fixed_distance = distance
        self.width, self.height = width, height

    def _pose_kinematic_robots(self) -> None:
        poses = self.sim.robot_poses()
        qpos = self.data.qpos
        for adr, (x, y, theta) in zip(self._qpos_adr, poses):
            qpos[adr:adr + 7] = [x, y, 0.0, np.cos(theta / 2), 0.0, 0.0, np.sin(theta / 2)]
        mujoco.mj_kinematics(self.model, self.data)

    def render(self) -> np.ndarray:
        """The current frame."""
        if self._pose_robots:
            self._pose_kinematic_robots()
        xy = self.sim.robot_poses()[:, :2]
        centre = xy.mean(axis=0)
        spread = float(np.max(np.linalg.norm(xy - centre, axis=1))) if len(xy) > 1 else 0.0
        self.camera.lookat[:] = [centre[0], centre[1], 0.1]
        self.camera.distance = self._fixed_distance or max(1.2, 3.5 * spread + 0.8)
        self.renderer.update_scene(self.data, camera=self.camera)
        flags = self.renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()


class VideoWriter:
    """Writes an mp4 of a run: call ``capture()`` after every control step; it grabs a frame
    whenever simulation time has reached the next frame time (``fps`` frames per simulated
    second), so the video plays in real time.

    The frames go to ffmpeg (imageio-ffmpeg's child process) under a temporary name beside
    ``path`` (``.<stem>.partial.mp4``: ffmpeg takes the container from the extension);
    `close` finishes the file, waits for ffmpeg to exit and renames it to ``path``, so a
    reader never sees a half-written ``path``. `discard` stops ffmpeg and removes the
    temporary file. As a context manager it closes on success and discards on an error.
    """

    def __init__(self, sim: Simulator, path: str | Path, fps: int = 30, width: int = 640,
                 height: int = 480):
        self.sim = sim
        self.path = Path(path)
        self.partial = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.fps = fps
        self.frames = 0
        self._frame_renderer = FrameRenderer(sim, width, height)
        try:
            self._writer = imageio.get_writer(str(self.partial), fps=fps, codec="libx264",
                                              macro_block_size=16, quality=7)
        except BaseException:
            self._frame_renderer.close()
            raise

    def capture(self) -> bool:
        """Append a frame if one is due; returns whether it did."""
        if self.sim.time + 1e-9 < self.frames / self.fps:
            return False
        self._writer.append_data(self._frame_renderer.render())
        self.frames += 1
        return True

    def _stop(self) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.close()  # closes ffmpeg's stdin and waits for it to exit
            finally:
                self._frame_renderer.close()

    def close(self) -> int:
        """Finish the file and put it at ``path``; returns the number of frames written.
        With no frame there is no valid video: nothing is left and 0 is returned."""
        if self._writer is None:
            return self.frames
        if self.frames == 0:
            self.discard()
            return 0
        self._stop()
        self.partial.replace(self.path)
        return self.frames

    def discard(self) -> None:
        """Stop ffmpeg and remove the unfinished file."""
        try:
            self._stop()
        finally:
            self.partial.unlink(missing_ok=True)

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()
