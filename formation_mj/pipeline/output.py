"""Run folders: checked before anything is made, written aside, swapped in whole.

A run folder holds the files of exactly one run. `RunFolder` enforces that:

- **Which folder may be used** (checked by the constructor, which creates nothing): one that
  does not exist yet (its missing parents are made), an empty folder, or — with
  ``overwrite=True`` — a folder holding an earlier run, which is then replaced whole. A
  folder holds a run when it has one of `RUN_MARKERS` (``metrics.json``, written by every
  scenario run, ``comparison.json`` by ``--backend both``). Refused, with a one-line
  `ConfigError` naming the field (``--out`` on the command line): an earlier run without
  ``overwrite``, any other non-empty folder (even with ``overwrite``: it is not ours to
  delete), a file, the file-system root, a name longer than the file system allows.
- **Whether it can be written** (`open`): the staging folder is made at once, so an
  unwritable place (a path under a regular file, ``/proc``, ``/sys``, a read-only mount)
  fails there, before the run starts; every `OSError` becomes a `ConfigError`.
- **Atomicity**: the run writes into the hidden staging folder ``.<name>.partial-<pid>``
  beside the target, and `commit` renames it onto the target in one step (after moving an
  overwritten run aside). A run that dies before — even by SIGKILL — leaves the target as
  it was: never a truncated ``trajectory.npz`` or ``metrics.json``, never files of two runs
  side by side. (A target that must stay in place — a mount point, the current folder —
  gets the staged entries moved in one by one instead, the run marker last.) `discard` (or
  leaving the ``with`` block without a commit) removes the staging folder and any parent
  folder ``open`` made; an abandoned staging folder of a dead process is removed by the next
  run into the same target.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
from contextlib import contextmanager
from pathlib import Path

from formation_mj.errors import ConfigError

RUN_MARKERS = ("metrics.json", "comparison.json")
STAGING_TAG = ".partial-"
ASIDE_TAG = ".old-"
STAGING_NAME_CHARS = 64  # of the target's name kept in the staging folder's name
LONGEST_INSIDE = 64  # bytes a run adds below its folder (e.g. "/plots/velocities.png")
SHOWN_CHARS = 160  # of the folder's name in an error message
LOCK_FILE = ".formation_mj.lock"  # FolderLock's file, there while a writer holds it


@contextmanager
def written_aside(path: str | Path):
    """A temporary name beside ``path`` (``.<stem>.partial-<pid><suffix>``: the suffix kept,
    for writers that add their own) to write the file under; renamed onto ``path`` when the
    block ends, removed when it raises — so ``path`` is the earlier file or the whole new
    one, never a truncated one (a full disk, a crash)."""
    path = Path(path)
    partial = path.with_name(f".{path.stem}{STAGING_TAG}{os.getpid()}{path.suffix}")
    try:
        yield partial
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


class FolderLock:
    """One writer at a time in a folder that is written in place (a training run, a
    comparison): an exclusive ``flock`` on ``folder/.formation_mj.lock``, which the kernel
    releases when the holder ends, even by SIGKILL. A second process asking for it gets a
    one-line `ConfigError` (``field``) naming the holder's pid, at once, before it writes.
    `release` removes the file (a lock taken on a file that was removed meanwhile is not
    kept: `acquire` checks that it holds the file the folder names).

    Used as ``with FolderLock(folder, field, "training"):``, or `acquire` / `release`.
    """

    def __init__(self, folder: str | Path, field: str, what: str):
        self.folder, self.field, self.what = Path(folder), field, what
        self.path = self.folder / LOCK_FILE
        self._fd: int | None = None

    def acquire(self) -> FolderLock:
        while True:
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as err:
                raise ConfigError(self.field,
                                  f"{self.folder}: cannot write there ({err.strerror or err})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
                os.close(fd)
                raise ConfigError(self.field, f"{self.folder}: another {self.what} (pid {holder}) is "
                                              f"writing there; wait for it to end or choose another "
                                              f"folder") from None
            try:
                current = os.stat(self.path).st_ino
            except FileNotFoundError:
                current = None
            if current == os.fstat(fd).st_ino:
                break
            os.close(fd)  # the holder removed it as we took it: take the new one
        try:  # who holds it, for the message above (a full disk may refuse even this)
            os.ftruncate(fd, 0)  # a file a killed holder left names its pid
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:
            pass
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            self.path.unlink(missing_ok=True)  # before the flock drops: see acquire
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def is_run_folder(path: Path) -> bool:
    """Whether ``path`` is a folder holding a run (one of `RUN_MARKERS`)."""
    return any((path / marker).is_file() for marker in RUN_MARKERS)


def _exists(path: Path) -> bool:
    """`Path.exists`, False for a name the file system cannot even look up (too long)."""
    try:
        return path.exists()
    except OSError:
        return False


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        pass
    return True


def _stays_in_place(path: Path) -> bool:
    """A folder that must not be renamed: a mount point (rename fails), or the current
    folder or one above it (renaming would carry the shell's current folder away)."""
    cwd = Path.cwd()
    return os.path.ismount(path) or path == cwd or path in cwd.parents


def _move_entries(path: Path, staging: Path, aside: Path | None) -> None:
    """Replace ``path``'s content by ``staging``'s, entry by entry (a folder that stays in
    place): the earlier run's entries into ``aside``, then the new ones, the run markers
    last so that the folder only counts as a run once it is whole."""
    if aside is not None:
        aside.mkdir()
        for entry in path.iterdir():
            os.rename(entry, aside / entry.name)
    for entry in sorted(staging.iterdir(), key=lambda e: e.name in RUN_MARKERS):
        os.rename(entry, path / entry.name)


def linked_folder(path: Path, field: str, shown: str | None = None) -> Path:
    """The folder that the symbolic link ``path`` names: what is written "into" the link goes
    there, and the link stays. `ConfigError` (``field``) for a link to something that is not
    a folder, or to nothing."""
    target = Path(path).resolve()
    if not target.is_dir():
        raise ConfigError(field, f"{shown or path}: is a symbolic link to {target}, which is not a folder; "
                                 f"link to a folder (the output goes into it) or give the folder itself")
    return target


def _is_link(path: Path) -> bool:
    try:
        return path.is_symlink()
    except OSError:  # a name too long to look up: _check says so
        return False


class RunFolder:
    """The folder ``path`` for one run; see the module docstring.

    Args:
        path: the target folder (a symbolic link to a folder: the run is written into the
            folder it links to, and the link stays).
        overwrite: replace a folder that holds an earlier run.
        field: how errors name the folder (``--out`` on the command line).
    """

    def __init__(self, path: str | Path, *, overwrite: bool = False, field: str = "out_dir"):
        self.field = field
        self.shown = str(path)
        # lexical: "runs/.." is the current folder, as the user wrote it
        self.path = Path(os.path.abspath(os.fspath(path)))
        self.overwrite = overwrite
        self.staging: Path | None = None
        self._place = self.path  # where commit() puts the run (see part())
        self._made: list[Path] = []  # parents open() created, deepest last
        if _is_link(self.path):  # a link to a folder: the run goes into the folder it names
            self._place = linked_folder(self.path, self.field, self.shown)
        self._check()

    def part(self, name: str) -> RunFolder:
        """The run folder of one part of this run (``--backend both``: kinematic/,
        mujoco/): staged and put inside this folder's staging copy, so that it is committed
        with it, while it reports (``path``, messages) its final place ``path/name``."""
        inside = self.open() / name
        part = RunFolder(inside, field=self.field)
        part.path, part.shown = self.path / name, f"{self.shown.rstrip('/')}/{name}"
        part._place = inside
        return part

    def _error(self, message: str) -> ConfigError:
        shown = self.shown  # a 10,000-character path would not make a readable line
        if len(shown) > SHOWN_CHARS:
            shown = f"{shown[:SHOWN_CHARS // 2]}...({len(shown)} characters)"
        return ConfigError(self.field, f"{shown}: {message}")

    def _check(self) -> None:
        path = self.path
        if path.parent == path:
            raise self._error("the file-system root cannot be a run folder")
        existing = next(p for p in (path, *path.parents) if _exists(p))
        if not existing.is_dir():
            raise self._error(f"{existing} is a file, not a folder")
        try:
            name_max = os.pathconf(existing, "PC_NAME_MAX")
            path_max = os.pathconf(existing, "PC_PATH_MAX")
        except (OSError, ValueError):
            name_max, path_max = 255, 4096
        for part in path.relative_to(existing).parts:
            if len(os.fsencode(part)) > name_max:
                raise self._error(f"a name of {len(os.fsencode(part))} bytes is longer than "
                                  f"the {name_max} the file system allows")
        longest = len(os.fsencode(str(path))) + len(STAGING_TAG) + 16 + LONGEST_INSIDE
        if longest >= path_max:
            raise self._error(f"the path is too long ({len(os.fsencode(str(path)))} bytes; "
                              f"the file system allows {path_max} with the run's files)")
        if path.is_dir():
            if is_run_folder(path):
                if not self.overwrite:
                    raise self._error("holds an earlier run; choose another folder or add "
                                      "--overwrite to replace it")
            elif any(path.iterdir()):
                raise self._error("is not empty and holds no run; choose a new or empty "
                                  "folder")

    # --- making, committing, discarding ---------------------------------------------------
    def open(self) -> Path:
        """Make the staging folder (and the target's missing parents); returns it."""
        if self.staging is not None:
            return self.staging
        try:
            missing = [p for p in reversed(self._place.parents) if not _exists(p)]
            for parent in missing:  # one level at a time: no recursion on deep paths
                parent.mkdir()
                self._made.append(parent)
            self._remove_abandoned()
            staging = self._place.parent / (f".{self._place.name[:STAGING_NAME_CHARS]}"
                                            f"{STAGING_TAG}{os.getpid()}")
            if staging.exists():  # left by this very process (an earlier, failed run)
                shutil.rmtree(staging)
            staging.mkdir()
            self.staging = staging
        except OSError as err:
            self.discard()
            raise self._error(f"cannot write there ({err.strerror or err})") from None
        return staging

    def _remove_abandoned(self) -> None:
        """Staging and set-aside folders of dead processes for this same target."""
        prefix = f".{self._place.name[:STAGING_NAME_CHARS]}"
        for tag in (STAGING_TAG, ASIDE_TAG):
            for old in self._place.parent.glob(f"{prefix}{tag}*"):
                pid = old.name[len(prefix) + len(tag):]
                if pid.isdigit() and int(pid) != os.getpid() and not _pid_alive(int(pid)):
                    shutil.rmtree(old, ignore_errors=True)

    def commit(self) -> Path:
        """Put the staged run in place of the target; returns the target (``path``)."""
        if self.staging is None:
            raise RuntimeError("RunFolder.commit() before open()")
        path, staging, aside = self._place, self.staging, None
        try:
            if path.is_dir() and any(path.iterdir()):
                if not (self.overwrite and is_run_folder(path)):
                    self.staging = None  # keep the run: it is named in the message
                    raise self._error(f"was filled by someone else during the run; this run "
                                      f"is kept in {staging}")
                aside = path.parent / f".{path.name[:STAGING_NAME_CHARS]}{ASIDE_TAG}{os.getpid()}"
            if path.is_dir() and _stays_in_place(path):
                _move_entries(path, staging, aside)
            else:
                if aside is not None:
                    os.rename(path, aside)
                os.rename(staging, path)  # replaces an empty folder in the same step
        except OSError as err:
            if aside is not None and aside.exists() and not path.exists():
                os.rename(aside, path)  # put the earlier run back
            raise self._error(f"cannot write there ({err.strerror or err})") from None
        self.staging, self._made = None, []
        for leftover in (staging, aside):
            if leftover is not None:
                shutil.rmtree(leftover, ignore_errors=True)
        return self.path

    def discard(self) -> None:
        """Remove the staging folder and the parents `open` made (if still empty)."""
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None
        for parent in reversed(self._made):
            try:
                parent.rmdir()
            except OSError as err:
                if err.errno not in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOENT):
                    raise
        self._made = []

    def __enter__(self) -> RunFolder:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.discard()  # no-op after a commit
