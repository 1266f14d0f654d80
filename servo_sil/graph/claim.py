"""One run, one folder: the exclusive claim of ``runs/<name>/`` before anything starts.

A run's folder is made under a temporary name with its lock file (``run.lock``) locked, then
renamed to ``runs/<name>``: the rename is atomic and fails when the name is taken, so of two
runs started together with one name exactly one gets it, and the other is refused before it
starts anything. The lock is an ``flock`` (:mod:`servo_sil.locks`) held by the launcher and
inherited by its node processes, so it lasts as long as any process of the run, however they
end.

``--overwrite`` replaces a finished run whole: its folder and its bag are removed first, unless
a live run holds them (the run's lock, a live process of its ``pids.json`` that runs this run's
files, the domain lock of its settings, a recorder still writing its bag): then it is refused.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from servo_sil.errors import SilError
from servo_sil.graph.run_folder import LOCK_FILE, RunFolder
from servo_sil.locks import DOMAIN_LOCK_DIR, lock_file, locked_by


class RunClaim:
    """A run folder claimed by this process: :attr:`fd` is its locked ``run.lock`` (pass it to
    the node processes); :meth:`release` lets it go (the nodes keep it until they exit)."""

    def __init__(self, path: Path, fd: int) -> None:
        self.path = path
        self.fd: int | None = fd

    def release(self) -> None:
        fd, self.fd = self.fd, None
        if fd is not None:
            os.close(fd)


def claim_run_folder(run_dir: Path, bag_dir: Path | None, overwrite: bool = False) -> RunClaim:
    """Claim ``run_dir`` for a new run (see the module docstring); SilError if it is taken.

    ``overwrite``: remove the earlier run of that name first (its folder and ``bag_dir``), unless
    a live run holds it.
    """
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    if not overwrite:
        if run_dir.exists():
            raise _taken(run_dir)
        return _claim(run_dir)
    with _exclusive(run_dir.parent):  # one replacement at a time: none removes a live claim
        remove_run(run_dir, bag_dir)
        return _claim(run_dir)


@contextlib.contextmanager
def _exclusive(folder: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``folder`` (waiting for it) for the block."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _claim(run_dir: Path) -> RunClaim:
    """Make ``run_dir`` with its locked lock file, by an atomic rename (SilError: taken)."""
    name = run_dir.name
    staging = Path(tempfile.mkdtemp(prefix=f".{name}.claim-", dir=run_dir.parent))
    fd = os.open(staging / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    lock_file(fd)  # a new file: nobody else can hold it
    os.write(fd, json.dumps({"pid": os.getpid(), "run": name}).encode())
    try:
        os.rename(staging, run_dir)  # atomic; fails when run_dir exists (and is not empty)
    except OSError:
        os.close(fd)
        shutil.rmtree(staging, ignore_errors=True)
        raise _taken(run_dir) from None
    return RunClaim(run_dir, fd)


def _taken(run_dir: Path) -> SilError:
    return SilError(
        f"run name {run_dir.name!r} is used already ({run_dir} exists): choose another --name,"
        " or --overwrite to replace that run (its folder and bag)"
    )


def live_holder(run_dir: Path) -> str | None:
    """What keeps the run of ``run_dir`` alive (a process, its domain), or None."""
    processes = {}
    with contextlib.suppress(OSError, ValueError, AttributeError):
        pids = json.loads(RunFolder(run_dir).pids.read_text())
        processes = {name: int(pid) for name, pid in pids.items() if _runs_from(int(pid), run_dir)}
    if (pid := locked_by(RunFolder(run_dir).lock)) is not None:
        # /proc/locks names the process that took the lock (the launcher), maybe dead by now.
        if pid and Path(f"/proc/{pid}").exists():
            return f"pid {pid}"
        return next((f"its process {n} (pid {p})" for n, p in processes.items()), "a process")
    for name, pid in processes.items():
        return f"its process {name} (pid {pid})"
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        domain = int(RunFolder(run_dir).read_settings()["ros_domain_id"])
        lock = DOMAIN_LOCK_DIR / f"domain-{domain}.lock"
        if locked_by(lock) is not None and json.loads(lock.read_text()).get("run") == run_dir.name:
            return f"the lock of ROS_DOMAIN_ID={domain}"
    return None


def _runs_from(pid: int, run_dir: Path) -> bool:
    """``pid`` is alive and runs files of ``run_dir`` (its command line names them)."""
    try:
        command = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[-1][:1]
    except OSError:
        return False
    return state != "Z" and str(run_dir) in command


def remove_run(run_dir: Path, bag_dir: Path | None) -> None:
    """Remove a finished run's folder and bag (``--overwrite``); SilError if it is live."""
    if (holder := live_holder(run_dir)) is not None:
        raise SilError(
            f"--overwrite: run {run_dir.name!r} is live ({holder} holds {run_dir}): stop it"
            " first, or choose another --name"
        )
    if bag_dir is not None and bag_dir.exists():
        writers = [p for p in bag_dir.glob("*.mcap") if locked_by(p) is not None]
        if writers:
            raise SilError(
                f"--overwrite: the bag {bag_dir} is still being written (by process"
                f" {locked_by(writers[0])}): stop that run first, or choose another --name"
            )
    for folder in (run_dir, bag_dir):
        if folder is None or not folder.exists():
            continue
        # Renamed away first (atomic), so no run ever sees a half-removed folder under the name.
        trash = Path(tempfile.mkdtemp(prefix=f".{folder.name}.removing-", dir=folder.parent))
        with contextlib.suppress(FileNotFoundError):
            os.rename(folder, trash / folder.name)
        shutil.rmtree(trash, ignore_errors=True)
