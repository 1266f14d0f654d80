"""Test helper: a plain rclpy subscriber of /diagnostics in a process of its own.

``python diagnostics_listener.py OUT READY SECONDS``: subscribes to ``/diagnostics`` with an
ordinary rclpy subscription (default QoS, executor callbacks), writes ``READY`` once subscribed
and appends one JSON line per status received to ``OUT`` (level, name, message, hardware_id,
values), until SIGTERM or SECONDS have passed.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ros_node import shut_down


def main() -> None:
    out, ready, seconds = Path(sys.argv[1]), Path(sys.argv[2]), float(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node("diagnostics_listener")
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))

    def on_array(array: DiagnosticArray) -> None:
        with out.open("a") as file:
            for status in array.status:
                record = {
                    "level": status.level[0] if isinstance(status.level, bytes) else status.level,
                    "name": status.name,
                    "message": status.message,
                    "hardware_id": status.hardware_id,
                    "values": {kv.key: kv.value for kv in status.values},
                    "stamp": array.header.stamp.sec + 1e-9 * array.header.stamp.nanosec,
                }
                file.write(json.dumps(record) + "\n")

    node.create_subscription(DiagnosticArray, "/diagnostics", on_array, 100)
    ready.write_text("subscribed")
    deadline = time.monotonic() + seconds
    while not stop and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    shut_down(node)


if __name__ == "__main__":
    main()
