"""Memory a command may plan to use: work whose arrays would not fit is refused before it starts."""

from __future__ import annotations

import os

from servo_sil.errors import SilError

#: Share of the memory available now that one command may plan to use.
MEMORY_SHARE = 0.5


def available_memory() -> int | None:
    """Bytes of memory available to new allocations now (``MemAvailable``), None if unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as stream:
            for line in stream:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def format_bytes(count: float) -> str:
    """``1.5 GiB``, ``209 GiB``, ``12 MiB``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(count) < 1024 or unit == "PiB":
            return f"{count:.3g} {unit}"
        count /= 1024
    return f"{count:.3g} PiB"  # pragma: no cover


def require_memory(needed: float, what: str, hint: str) -> None:
    """Refuse (``SilError``) work that needs more than half the memory available now.

    Parameters
    ----------
    needed : float
        Bytes the work would allocate.
    what : str
        What it is, e.g. ``"2e9 samples of 14 columns"``.
    hint : str
        What the user can do instead.
    """
    available = available_memory()
    if available is None or needed <= MEMORY_SHARE * available:
        return
    raise SilError(
        f"{what} would need {format_bytes(needed)} of memory, more than half of the"
        f" {format_bytes(available)} available: {hint}"
    )
