"""Long commands (``demo``, ``sweep``, ``tune``, ``bench``): checked before the work, stopped by a
signal, and what finished is kept.

SIGINT, SIGTERM and SIGHUP end the work (``StopSignals``: a second signal only counts, so the
results of what finished are still written); the command says what it finished and what it
kept, and exits with 128 + the signal number. A graph run stopped by a signal ends its
:func:`~servo_sil.launch.launch` with that status: :func:`stop_signal_of` turns it back into the
stop of the whole command.
"""

from __future__ import annotations

import os
import signal
import tempfile
from pathlib import Path

from servo_sil.errors import SilError
from servo_sil.processes import StopRequestedError, StopSignals

__all__ = ["StopRequestedError", "StopSignals", "check_writable", "signal_name", "stop_signal_of"]


def signal_name(signum: int) -> str:
    """``SIGINT``, ``SIGTERM``, ..."""
    return signal.Signals(signum).name


def stop_signal_of(status: int) -> int | None:
    """The stop signal a run's exit status (128 + signum) says ended it, else None."""
    signum = status - 128
    return signum if signum in {int(s) for s in StopSignals.SIGNALS} else None


def check_writable(folder: Path, option: str) -> Path:
    """Refuse, before any work, an output folder the results could not be written to: a file
    is written (and removed) in it or, where it does not exist yet, in its nearest existing
    parent; nothing is left behind (the folder is made when the results are written)."""
    ancestor = folder
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    try:
        if not ancestor.is_dir():
            raise NotADirectoryError(f"{ancestor} is a file")
        handle, probe = tempfile.mkstemp(dir=ancestor, prefix=".servo-sil-write-test-")
        os.close(handle)
        os.unlink(probe)
    except OSError as error:
        reason = error.strerror or str(error)
        raise SilError(
            f"{option} {folder}: cannot write there ({reason}); choose another folder"
        ) from None
    return folder
