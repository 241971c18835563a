"""Worker processes that end with their parent.

A pool's workers (`formation_mj.rl.tasks`, the gap study, the training vector's workers) are
spawned processes; if the process that started them is killed outright (SIGKILL, the OOM
killer) they would be reparented and run on — about 460 MB each, with multiprocessing's
resource tracker beside them. `die_with_parent` (a pool initializer, or the first call of a
worker) asks Linux to send the worker SIGTERM when its parent dies (``prctl(PR_SET_PDEATHSIG)``),
and ends it at once if the parent is already gone. Elsewhere it does nothing. Imports nothing
of the package.
"""

from __future__ import annotations

import os
import signal
import sys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(parent: int | None = None, signum: int = signal.SIGTERM) -> None:
    """In a worker: ``signum`` when the parent dies (Linux; SIGTERM lets the worker tidy up,
    SIGKILL is for a worker whose own SIGTERM handler would only stop its current job and
    then wait for the dead parent's next one); exit now if ``parent`` (its pid, when the
    caller knows it) is already gone."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0)
    except (OSError, AttributeError):  # no prctl: the worker lives as before
        return
    if parent is not None and os.getppid() != parent:
        os._exit(1)  # the parent died before the request took effect
