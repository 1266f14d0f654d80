"""How a node loop stopped: a signal or a context shutdown is a stop, anything else a fault."""

from __future__ import annotations

import signal
from types import FrameType

import rclpy
from rclpy.executors import ExternalShutdownException


class StopSignal(KeyboardInterrupt):
    """SIGINT or SIGTERM in a node process (see :func:`install_stop_signals`)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


#: The stop signals this process received (:func:`install_stop_signals`).
_RECEIVED: list[int] = []


def install_stop_signals() -> None:
    """SIGINT and SIGTERM raise :class:`StopSignal` in the main thread, once; a later one only
    ends the wait for acknowledgements (:func:`stop_repeated`) while the process stops (the
    launcher sends SIGTERM after its grace, SIGKILL if it must).

    In place of rclpy's handlers, which shut the context down at once: the process can then
    still wait for its subscribers (the recorder) to acknowledge every message it published
    before it exits, and nothing of the run is lost; a dead recorder, whose readers stay matched
    until their lease expires, is not waited for past the launcher's second signal.
    """
    received = _RECEIVED

    def handler(signum: int, _frame: FrameType | None) -> None:
        received.append(signum)
        if len(received) == 1:
            raise StopSignal(signum)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def first_stop_signal() -> int | None:
    """The first stop signal this process received (None: none)."""
    return _RECEIVED[0] if _RECEIVED else None


def stop_repeated() -> bool:
    """A second stop signal came: stop waiting for anyone (:func:`install_stop_signals`)."""
    return len(_RECEIVED) > 1


def is_stop(error: BaseException) -> bool:
    """True for Ctrl-C, SIGTERM (rclpy shuts the context down) and errors after a shutdown."""
    if isinstance(error, (KeyboardInterrupt, ExternalShutdownException, SystemExit)):
        return True
    return not rclpy.ok()  # publish/spin on a context that SIGTERM shut down


def stopped_by(error: BaseException) -> str:
    """A short reason for the statistics: ``SIGINT``, ``shutdown (SIGTERM)``, or the error."""
    if isinstance(error, StopSignal):
        return signal.Signals(error.signum).name
    if isinstance(error, KeyboardInterrupt):
        return "SIGINT"
    if is_stop(error):
        return "shutdown (SIGTERM)"
    return f"{type(error).__name__}: {error}"
