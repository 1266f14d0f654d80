"""How a node loop stopped: a signal or a context shutdown is a stop, anything else a fault."""

from __future__ import annotations

import rclpy
from rclpy.executors import ExternalShutdownException


def is_stop(error: BaseException) -> bool:
    """True for Ctrl-C, SIGTERM (rclpy shuts the context down) and errors after a shutdown."""
    if isinstance(error, (KeyboardInterrupt, ExternalShutdownException, SystemExit)):
        return True
    return not rclpy.ok()  # publish/spin on a context that SIGTERM shut down


def stopped_by(error: BaseException) -> str:
    """A short reason for the statistics: ``SIGINT``, ``shutdown (SIGTERM)``, or the error."""
    if isinstance(error, KeyboardInterrupt):
        return "SIGINT"
    if is_stop(error):
        return "shutdown (SIGTERM)"
    return f"{type(error).__name__}: {error}"
