"""Advisory file locks (``flock``) that die with their holder: a live writer, a domain in use.

A ``flock`` lock belongs to an open file; the kernel drops it when the last process holding that
file exits, however it exits (SIGKILL included), so a lock never outlives its owner and never
needs cleaning up. Used for:

- the bag writer, which locks its ``.mcap`` file while it writes it, so ``bag repair`` can refuse
  a bag whose recorder is still alive (:func:`locked_by`);
- ROS domain ids, one lock file each (:class:`DomainLock`), held by ``servo-sil run`` and its
  nodes, so two runs never share a domain.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

#: Folder of the per-domain lock files (shared by every user and clone on the machine).
DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "servo_sil-domains"


def lock_file(fd: int) -> bool:
    """Take an exclusive lock on open file ``fd`` without waiting; False if someone holds it."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError:  # a file system without flock: nothing to coordinate with
        return True
    return True


def locked_by(path: str | os.PathLike[str]) -> int | None:
    """PID of a live process holding a lock on ``path``, else None (0 if the PID is unknown)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _lock_holder_pid(os.fstat(fd)) or 0
        except OSError:
            return None
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def _lock_holder_pid(stat: os.stat_result) -> int | None:
    """The PID ``/proc/locks`` gives for an exclusive lock on the file (Linux), else None."""
    device = f"{os.major(stat.st_dev):02x}:{os.minor(stat.st_dev):02x}:{stat.st_ino}"
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        fields = line.split()
        # "1: FLOCK  ADVISORY  WRITE 12345 08:01:1234567 0 EOF"
        if len(fields) >= 6 and fields[1] == "FLOCK" and fields[5] == device:
            with contextlib.suppress(ValueError):
                return int(fields[4])
    return None


class DomainInUseError(Exception):
    """The domain's lock is held: ``owner`` says by whom (the JSON the holder wrote)."""

    def __init__(self, domain_id: int, owner: dict[str, Any]) -> None:
        super().__init__(domain_id, owner)
        self.domain_id = domain_id
        self.owner = owner


def domain_lock_name(domain_id: int, namespace: str = "") -> str:
    """``domain-7.lock``; under a namespace ``domain-7~robot1.lock`` (``/a/b``: ``~a~b``)."""
    return f"domain-{int(domain_id)}{namespace.replace('/', '~')}.lock"


class DomainLock:
    """The lock of one ROS domain id and namespace (``""``: the root namespace, where the
    graph's topics are ``/joint_states``...); :meth:`acquire` or raise
    :class:`DomainInUseError`. Graphs under different namespaces do not mix, so each pair of
    domain and namespace has its own lock.

    The holder writes ``{"pid", "run", "since"}`` into the file so that the next one can say who
    has the domain. Pass :attr:`fd` to child processes (``pass_fds``) to keep the domain locked
    until the last of them has exited.
    """

    def __init__(self, domain_id: int, folder: Path | None = None, namespace: str = "") -> None:
        self.domain_id = int(domain_id)
        self.namespace = namespace
        self.folder = folder or DOMAIN_LOCK_DIR
        self.path = self.folder / domain_lock_name(self.domain_id, namespace)
        self.fd: int | None = None

    def acquire(self, owner: str) -> DomainLock:
        """Lock the domain for ``owner`` (a run name); DomainInUseError if it is held."""
        self.folder.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(OSError):
            os.chmod(self.folder, 0o1777)  # every user's runs share the machine's domains
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        with contextlib.suppress(OSError):
            os.fchmod(fd, 0o666)
        if not lock_file(fd):
            try:
                text = os.pread(fd, 4096, 0).decode("utf-8", "replace")
                owner_info = json.loads(text) if text.strip() else {}
            except (OSError, ValueError):
                owner_info = {}
            os.close(fd)
            if not isinstance(owner_info, dict):
                owner_info = {}
            raise DomainInUseError(self.domain_id, owner_info)
        info = json.dumps({"pid": os.getpid(), "run": owner, "since": time.time()})
        os.ftruncate(fd, 0)
        os.pwrite(fd, info.encode(), 0)
        self.fd = fd
        return self

    def release(self) -> None:
        """Let the domain go (children that inherited :attr:`fd` keep it until they exit)."""
        fd, self.fd = self.fd, None
        if fd is not None:
            os.close(fd)

    def __enter__(self) -> DomainLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def domain_is_free(domain_id: int, folder: Path | None = None) -> bool:
    """True when no live process holds a lock of the domain, under any namespace (a snapshot:
    a run may take it next)."""
    folder = folder or DOMAIN_LOCK_DIR
    paths = [folder / domain_lock_name(domain_id), *folder.glob(f"domain-{int(domain_id)}~*.lock")]
    return all(locked_by(path) is None for path in paths)
