"""Long commands (``demo``, ``sweep``, ``tune``, ``bench``): checked before the work, stopped by a
signal, and what finished is kept.

SIGINT, SIGTERM and SIGHUP end the work (:class:`WorkSignals`: a later signal is only
remembered, so the results of what finished are still written); the command says what it
finished and what it kept, and exits with 128 + the signal number. A graph run stopped by a
signal ends its :func:`~servo_sil.graph.launch.launch` with that status: :func:`stop_signal_of`
turns it back into the stop of the whole command.
"""

from __future__ import annotations

import os
import signal
import tempfile
from pathlib import Path

from servo_sil.errors import SilError
from servo_sil.graph.processes import SignalScope, StopRequestedError

__all__ = [
    "StopRequestedError",
    "WorkSignals",
    "check_writable",
    "signal_name",
    "stop_signal_of",
]


class WorkSignals(SignalScope):
    """SIGINT, SIGTERM and SIGHUP of a long command (main thread only; else inert).

    The first signal raises :class:`StopRequestedError` where the work is; after it, or once
    :meth:`writing` was called, signals are only remembered (what finished is being written).
    ``first`` is the first signal, :attr:`status` 128 + it (None: no signal).
    """

    def __init__(self) -> None:
        super().__init__()
        self.first: int | None = None
        self._writing = False

    def _handle(self, signum: int, _frame: object) -> None:
        if self.first is None:
            self.first = signum
        if not self._writing:
            self._writing = True
            raise StopRequestedError(signum)
        os.write(2, f"{signal_name(signum)}: writing what finished, then stopping\n".encode())

    def writing(self) -> None:
        """From now on a signal is only remembered (the results are being written)."""
        self._writing = True

    @property
    def status(self) -> int | None:
        return None if self.first is None else 128 + self.first


def signal_name(signum: int) -> str:
    """``SIGINT``, ``SIGTERM``, ..."""
    return signal.Signals(signum).name


def stop_signal_of(status: int) -> int | None:
    """The stop signal a run's exit status (128 + signum) says ended it, else None."""
    signum = status - 128
    return signum if signum in {int(s) for s in SignalScope.SIGNALS} else None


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
