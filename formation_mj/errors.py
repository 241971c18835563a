"""Errors the library raises on purpose.

`ConfigError` is for bad input (a scenario file, a keyword, a condition value): it names
the source, the field and what is allowed, so the CLI can print one line and exit 2.
`SimulationDiverged` is for physics that blew up (NaN, MuJoCo warnings, or a finite state no
robot could reach, found by `formation_mj.physics.monitor`): it names the step and time at
which it was detected and why, so a NaN or a robot at 1000 m/s never leaves the simulator.
"""

from __future__ import annotations

import errno
import os
import shutil

# a writer failing with less than this free beside its file is taken for a full disk
DISK_FULL_BYTES = 1 << 20


class ConfigError(ValueError):
    """Invalid configuration value.

    Args:
        field: dotted name of the offending field, e.g. ``conditions.floor_friction``.
        message: what is wrong and what is allowed, e.g. ``"-1.0 is not in (0, 5]"``.
        source: the file the value came from, if any.
    """

    def __init__(self, field: str, message: str, source: str | None = None):
        self.field = field
        self.message = message
        self.source = source
        super().__init__(self._format())

    def _format(self) -> str:
        where = f"{self.source}: " if self.source else ""
        return f"{where}{self.field}: {self.message}"

    def with_source(self, source: str) -> ConfigError:
        """Return a copy of this error that names the file the value came from."""
        return ConfigError(self.field, self.message, source)


class SimulationDiverged(RuntimeError):
    """The physics produced NaN/Inf, MuJoCo raised a warning, or the state is implausible.

    Args:
        step: physics step index at which the divergence was detected.
        time: simulation time in seconds at that step.
        reason: what was detected (e.g. ``"NaN in qacc"``, a MuJoCo warning name, or
            ``"robot_2 body speed 331.3 m/s exceeds the bound 0.591 m/s ..."``).
    """

    def __init__(self, step: int, time: float, reason: str):
        self.step = step
        self.time = time
        self.reason = reason
        super().__init__(f"physics diverged at step {step} (t = {time:.4f} s): {reason}")


def as_disk_full(err: BaseException, path) -> BaseException:
    """``err`` — what a writer that does not say why raised (ffmpeg's broken pipe, torch's
    ``RuntimeError``) while writing ``path`` — as ``OSError(ENOSPC)`` naming ``path`` when the
    disk there has less than `DISK_FULL_BYTES` free; else ``err`` itself."""
    try:
        full = shutil.disk_usage(os.path.dirname(os.path.abspath(path))).free < DISK_FULL_BYTES
    except OSError:
        full = False
    return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path)) if full else err
