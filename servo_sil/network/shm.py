"""Fast DDS shared-memory files that dead runs of this project left in ``/dev/shm``: cleaned up.

Fast DDS's shared-memory transport keeps, per participant, a segment ``fastrtps_<id>`` with a lock
file ``fastrtps_<id>_el``, and per listening port ``fastrtps_port<N>``, ``fastrtps_port<N>_el`` and
``sem.fastrtps_port<N>_mutex``. A live owner holds an ``flock`` on the ``_el`` file; a process
killed with SIGKILL leaves all of them behind (half a megabyte each), and nothing removes them.

Only files of this project's own runs are touched, and only when no process holds them:

- the participant segments whose ``_el`` lock a node of the run held (read from ``/proc/locks``
  while the run went: :func:`segments_held_by`), recorded in ``runs/<name>/shm.json`` and, so that
  the next run on the domain can finish the job after a launcher that was killed, next to the
  domain's lock file;
- the port segments of the run's own domain (Fast DDS ports ``7400 + 250 * domain`` and up),
  cleaned while this run holds the domain's lock, so no other servo-sil run can be using them.

A file whose lock is held by a live process, or that belongs to another user, is never removed.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Iterable
from pathlib import Path

from servo_sil.locks import DOMAIN_LOCK_DIR, locked_by

SHM_DIR = Path("/dev/shm")
PARTICIPANT = re.compile(r"^fastrtps_([0-9a-f]{16})$")
PORT = re.compile(r"^fastrtps_port(\d+)$")

#: Fast DDS port mapping (the RTPS defaults): domain d uses ports PB + DG * d .. + DG - 1.
PORT_BASE, DOMAIN_GAIN = 7400, 250


def domain_ports(domain_id: int) -> range:
    """The UDP/SHM port numbers of one domain."""
    start = PORT_BASE + DOMAIN_GAIN * int(domain_id)
    return range(start, start + DOMAIN_GAIN)


def segments_held_by(pids: Iterable[int], folder: Path = SHM_DIR) -> set[str]:
    """Names of the participant segments whose ``_el`` lock one of ``pids`` holds now."""
    wanted = {int(p) for p in pids}
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return set()
    inodes: set[int] = set()
    for line in lines:
        fields = line.split()
        if (
            len(fields) >= 6
            and fields[1] == "FLOCK"
            and fields[4].isdigit()
            and int(fields[4]) in wanted
        ):
            with contextlib.suppress(ValueError, IndexError):
                inodes.add(int(fields[5].rsplit(":", 1)[1]))
    held = set()
    with contextlib.suppress(OSError):
        for entry in os.scandir(folder):
            if entry.name.endswith("_el") and entry.inode() in inodes:
                base = entry.name[: -len("_el")]
                if PARTICIPANT.match(base):
                    held.add(base)
    return held


def _remove_if_dead(base: str, extras: Iterable[str], folder: Path) -> bool:
    """Remove ``base`` and its companions when nobody holds ``base_el`` and they are ours."""
    path = folder / base
    lock = folder / f"{base}_el"
    try:
        if path.stat().st_uid != os.getuid():
            return False
    except OSError:
        return False
    if lock.exists() and locked_by(lock) is not None:
        return False
    for name in (base, f"{base}_el", *extras):
        with contextlib.suppress(OSError):
            (folder / name).unlink()
    return True


def clean(segments: Iterable[str], domain_id: int | None, folder: Path = SHM_DIR) -> list[str]:
    """Remove the dead ones of ``segments`` and the dead port segments of ``domain_id``."""
    removed = [
        s for s in sorted(set(segments)) if PARTICIPANT.match(s) and _remove_if_dead(s, (), folder)
    ]
    if domain_id is not None:
        ports = domain_ports(domain_id)
        with contextlib.suppress(OSError):
            for entry in list(os.scandir(folder)):
                match = PORT.match(entry.name)
                if (
                    match
                    and int(match.group(1)) in ports
                    and _remove_if_dead(entry.name, (f"sem.{entry.name}_mutex",), folder)
                ):
                    removed.append(entry.name)
    return removed


def registry(domain_id: int) -> Path:
    """Where the last run on a domain lists its segments (next to the domain's lock)."""
    return DOMAIN_LOCK_DIR / f"domain-{int(domain_id)}.shm.json"


def remember(segments: Iterable[str], *paths: Path) -> None:
    """Write the segment names to each of ``paths`` (JSON list)."""
    text = json.dumps(sorted(set(segments)))
    for path in paths:
        with contextlib.suppress(OSError):
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)


def recorded(path: Path) -> list[str]:
    """Segment names a run recorded (empty if none or unreadable)."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    return [str(v) for v in value] if isinstance(value, list) else []
