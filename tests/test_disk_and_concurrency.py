"""A disk that fills up, and two writers given the same folder at once.

The full disk is a real one: a small tmpfs, mounted in a private mount namespace
(``unshare -rm``, or ``-m`` as root: nothing outside the namespace sees it), filled by the
real commands — a run with its video, a comparison, a training and ``evaluate --video``.
Each must say so in one line (exit 2), leave no file half-written, keep what a second try
needs (an earlier run, the finished tasks, the last whole checkpoint) and, once there is
room again, finish from there.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from formation_mj.errors import ConfigError
from formation_mj.pipeline.output import LOCK_FILE, FolderLock

REPO = Path(__file__).resolve().parent.parent
CLI = f"{sys.executable} -m formation_mj.cli"
NO_SPACE = "No space left on device"


def _unshare() -> list[str] | None:
    """How to get a private mount namespace here: as a user namespace's root (``-rm``, where
    user namespaces are allowed) or as root itself (``-m``); None where neither works."""
    if shutil.which("unshare") is None:
        return None
    for flags in (["-rm"], ["-m"]):
        probe = subprocess.run(["unshare", *flags, "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                               capture_output=True)
        if probe.returncode == 0:
            return ["unshare", *flags]
    return None


UNSHARE = _unshare()
small_disk = pytest.mark.skipif(UNSHARE is None, reason="no private tmpfs mount here (unshare -rm / -m)")


def _on_small_disk(tmp_path: Path, size: str, script: str) -> Path:
    """Run the shell ``script`` with a tmpfs of ``size`` mounted at ``$DISK``; each line's
    ``$(out NAME)`` keeps its stderr and exit status as ``NAME.err``, ``NAME.rc``. Returns a
    copy of the disk (under ``disk/``) with those files beside it."""
    disk, kept = tmp_path / "disk", tmp_path / "kept"
    disk.mkdir()
    kept.mkdir()
    body = (f'mount -t tmpfs -o size={size} tmpfs "$DISK"\n'
            'run() { name=$1; shift; "$@" >"$KEPT/$name.out" 2>"$KEPT/$name.err"; '
            'echo $? >"$KEPT/$name.rc"; }\n'
            'room() { mount -o remount,size=$1 "$DISK"; }\n'
            f'{script}\n'
            'cp -a "$DISK" "$KEPT/disk"\n')
    env = dict(os.environ, DISK=str(disk), KEPT=str(kept), MUJOCO_GL="egl",
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([*UNSHARE, "sh", "-c", body], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return kept


def _failed_on_full_disk(kept: Path, name: str) -> str:
    """The one error line of command ``name``, which must have exited 2 for a full disk."""
    err = (kept / f"{name}.err").read_text()
    assert (kept / f"{name}.rc").read_text().strip() == "2", err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and NO_SPACE in lines[0], err
    return lines[0]


def _succeeded(kept: Path, name: str) -> str:
    err = (kept / f"{name}.err").read_text()
    assert (kept / f"{name}.rc").read_text().strip() == "0", err
    return (kept / f"{name}.out").read_text()


def _hidden(folder: Path) -> list[Path]:
    """Staging folders, partial and temporary files anywhere under ``folder``."""
    return [p for p in folder.rglob(".*")]


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@small_disk
@pytest.mark.slow
def test_a_run_whose_video_fills_the_disk_keeps_the_earlier_run(tmp_path):
    """An earlier run (no video, ~0.6 MB) is overwritten by one with a video (~1.5 MB) on a
    disk with ~0.4 MB left: one line naming the folder and the full disk, exit 2, the earlier
    run byte for byte as it was, no staging folder or partial video; with room, it works."""
    kept = _on_small_disk(tmp_path, "4m", f"""
        run first {CLI} run s001_ll --backend kinematic --out "$DISK/run" --no-progress
        cp -a "$DISK/run" "$KEPT/earlier"
        room 1m
        run full {CLI} run s001_ll --backend kinematic --out "$DISK/run" --no-progress --video --overwrite
        cp -a "$DISK" "$KEPT/after_full"
        room 4m
        run again {CLI} run s001_ll --backend kinematic --out "$DISK/run" --no-progress --video --overwrite
    """)
    _succeeded(kept, "first")
    line = _failed_on_full_disk(kept, "full")
    assert line.startswith("error: --out: ") and "/run: cannot write there" in line
    after = kept / "after_full"
    assert _digest(after / "run") == _digest(kept / "earlier")
    assert not (after / "run" / "video.mp4").exists() and _hidden(after) == []
    _succeeded(kept, "again")
    assert (kept / "disk" / "run" / "video.mp4").stat().st_size > 100_000
    assert _hidden(kept / "disk") == []


@small_disk
def test_a_comparison_that_fills_the_disk_keeps_its_tasks_and_resumes(tmp_path):
    """The task files are written (~30 kB) but the report (~130 kB) does not fit: one line
    saying how many tasks are kept and to run the same command again, no report file
    half-made or left; with room, the same command reuses both tasks and writes the report."""
    command = (f'{CLI} compare --task transport --policies s000_saturated_tracking --episodes 1 '
               f'--max-steps 50 --grid floor_friction=1,0.5 --out "$DISK/cmp" --no-progress')
    kept = _on_small_disk(tmp_path, "60k", f"""
        run full {command}
        cp -a "$DISK" "$KEPT/after_full"
        room 1m
        run again {command}
    """)
    line = _failed_on_full_disk(kept, "full")
    assert "kept the 2 of 2 tasks finished" in line and "run the same command to resume" in line
    after = kept / "after_full" / "cmp"
    assert sorted(p.name for p in (after / "tasks").iterdir()) == ["p00_c000.json", "p00_c001.json"]
    assert not any((after / name).exists()
                   for name in ("report.md", "episodes.csv", "heatmaps", "pareto.png"))
    assert _hidden(after) == []  # no partial file, and the lock is gone
    assert "computed 0 tasks, reused 2" in _succeeded(kept, "again")
    assert (kept / "disk" / "cmp" / "report.md").is_file()


@small_disk
@pytest.mark.slow
def test_a_training_that_fills_the_disk_leaves_whole_checkpoints_and_resumes(tmp_path):
    """The disk fills while the final model is saved (the checkpoint, ~160 kB, fits; the
    model.zip beside it does not): one line naming the last whole checkpoint and --resume;
    no truncated zip and no safe-format policy claiming to be whole; with room, --resume
    continues from it to the new total."""
    command = f'{CLI} train transport --timesteps 512 --n-envs 1 --out "$DISK/tr" --no-progress'
    kept = _on_small_disk(tmp_path, "260k", f"""
        run full {command}
        cp -a "$DISK" "$KEPT/after_full"
        room 4m
        run again {CLI} train transport --timesteps 4000 --n-envs 1 --out "$DISK/tr" --no-progress --resume
    """)
    line = _failed_on_full_disk(kept, "full")
    assert "the last whole checkpoint is checkpoints/ppo_2240_steps.zip" in line and "--resume" in line
    after = kept / "after_full" / "tr"
    for archive in after.rglob("*.zip"):
        with zipfile.ZipFile(archive) as z:
            assert z.testzip() is None, archive
    assert not (after / "policy.json").exists() and _hidden(after) == []
    assert "trained 4480 timesteps" in _succeeded(kept, "again")
    assert (kept / "disk" / "tr" / "policy.json").is_file()


@small_disk
def test_an_evaluation_video_on_a_full_disk_leaves_nothing(tmp_path):
    command = (f'{CLI} evaluate assets/policies/ppo_tracking/seed_0 --episodes 1 --video "$DISK/v.mp4" '
               '--out "$DISK/e.json"')
    kept = _on_small_disk(tmp_path, "100k", f"""
        run full {command}
    """)
    line = _failed_on_full_disk(kept, "full")
    assert line.startswith("error: ") and "/v.mp4: cannot write there" in line
    assert list((kept / "disk").iterdir()) == []


# --- two writers, one folder ---------------------------------------------------------------
def _start(*args: str) -> subprocess.Popen:
    env = dict(os.environ, MUJOCO_GL="egl",
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-m", "formation_mj.cli", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_a_second_comparison_into_a_busy_folder_is_refused_at_once(tmp_path):
    out = tmp_path / "cmp"
    args = ("compare", "--task", "transport", "--policies", "s000_saturated_tracking", "--episodes", "2",
            "--max-steps", "100", "--grid", "floor_friction=1,0.5", "--out", str(out), "--no-progress")
    first = _start(*args)
    deadline = time.time() + 120
    while not (out / LOCK_FILE).exists() and first.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    second = _start(*args)
    err = second.communicate(timeout=120)[1]
    assert first.wait(timeout=300) == 0, first.stderr.read()
    assert second.returncode == 2, err
    assert err.strip() == (f"error: --out: {out}: another comparison (pid {first.pid}) is writing there; "
                           f"wait for it to end or choose another folder")
    assert (out / "report.md").is_file() and not (out / LOCK_FILE).exists()


def test_folder_lock_is_exclusive_named_and_dropped_by_a_killed_holder(tmp_path):
    """The flock is the kernel's: a holder killed by SIGKILL drops it (its file stays, naming
    the dead pid, and the next writer takes it over); `release` removes the file."""
    folder = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; sys.path.insert(0, sys.argv[1]);"
        "from formation_mj.pipeline.output import FolderLock;"
        "FolderLock(sys.argv[2], 'out_dir', 'training').acquire(); print('held', flush=True); "
        "time.sleep(60)"),
        str(REPO), str(folder)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ConfigError, match=rf"another training \(pid {holder.pid}\) is writing there"):
            FolderLock(folder, "out_dir", "training").acquire()
    finally:
        holder.kill()
        holder.wait()
    assert (folder / LOCK_FILE).read_text().strip() == str(holder.pid)
    with FolderLock(folder, "out_dir", "training"):
        assert (folder / LOCK_FILE).read_text().strip() == str(os.getpid())
    assert not (folder / LOCK_FILE).exists()
