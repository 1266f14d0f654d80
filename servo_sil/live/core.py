"""Pure parts of the live view (no rclpy, no server): names, thinning, addresses, values.

Parameter names follow foxglove_bridge: ``<fully qualified node name>.<parameter name>``, e.g.
``/servo_simulator.active_controller``, so the Foxglove app's Parameters panel groups them by
node.
"""

from __future__ import annotations

import ipaddress
import math
from typing import Any

#: WebSocket subprotocols of the Foxglove WebSocket protocol v1, as the Foxglove app offers them:
#: the spec's name and the name foxglove-sdk servers (0.16 to 0.30 at least) accept, which speak
#: the same messages.
SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")
#: Separator between node and parameter in a protocol parameter name (as foxglove_bridge).
PARAMETER_SEPARATOR = "."


def parameter_name(node: str, parameter: str) -> str:
    """Protocol name of ``parameter`` of ``node`` (``node`` with or without its leading /)."""
    return f"/{node.lstrip('/')}{PARAMETER_SEPARATOR}{parameter}"


def split_parameter_name(name: str) -> tuple[str, str]:
    """``(node, parameter)`` of a protocol parameter name; ValueError if it has no node part.

    The node is everything before the first separator (node names have no dots; parameter
    names may, e.g. ``qos_overrides./clock.publisher.depth``).
    """
    node, separator, parameter = name.partition(PARAMETER_SEPARATOR)
    node = node.strip()
    if not separator or not parameter or node.strip("/") == "":
        raise ValueError(
            f"parameter name {name!r} is not of the form /node{PARAMETER_SEPARATOR}parameter"
        )
    return "/" + node.lstrip("/"), parameter


def is_loopback(address: str) -> bool:
    """True if ``address`` only listens on this machine (127.0.0.0/8, ::1, localhost)."""
    if address == "localhost":
        return True
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return False


class RateLimiter:
    """At most ``max_rate`` messages per second per topic, in wall time (0: no limit).

    Messages are let through on a grid of ``1 / max_rate`` s of the monotonic clock: the first
    one at or after each grid point, so a 1 kHz topic at 100 Hz sends every 10th message, and a
    topic slower than ``max_rate`` sends everything. After a pause the grid restarts.
    """

    def __init__(self, max_rate: float) -> None:
        if not (max_rate >= 0.0 and math.isfinite(max_rate)):
            raise ValueError(f"max_rate must be a finite rate >= 0 Hz, got {max_rate!r}")
        self.max_rate = float(max_rate)
        self.min_gap_ns = round(1e9 / max_rate) if max_rate > 0.0 else 0
        self._due: dict[str, int] = {}

    def allow(self, topic: str, now_ns: int) -> bool:
        """Whether a message of ``topic`` received at ``now_ns`` (monotonic) is sent."""
        gap = self.min_gap_ns
        if gap == 0:
            return True
        due = self._due.get(topic)
        if due is not None and now_ns < due:
            return False
        late = due is None or now_ns - due >= gap
        self._due[topic] = now_ns + gap if late or due is None else due + gap
        return True


def coerce_value(value: Any, current_type: int | None) -> Any:
    """A value from the protocol, fitted to the parameter's current ROS type where that is
    lossless: a whole number for a double parameter (JSON writes 2.0 as 2) becomes a float, a
    list of numbers for a double array becomes floats. Anything else is left for the node to
    judge (and refuse, with its own reason)."""
    double, double_array = 3, 8  # rcl_interfaces/ParameterType
    if current_type == double and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if (
        current_type == double_array
        and isinstance(value, list)
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ):
        return [float(v) for v in value]
    return value
