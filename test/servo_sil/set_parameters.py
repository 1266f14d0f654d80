"""Test helper: set parameters of live nodes through their standard set_parameters services.

``set_parameters.py TRIGGER JSON``: JSON is a list of ``[node, name, value]``; the helper connects
to every service first, waits until the file TRIGGER exists (max 60 s), then makes the calls in
order, as fast as they answer, and prints one JSON line per call: ``[node, name, successful,
reason]``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import rclpy
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter


def main(trigger: str, calls_json: str) -> int:
    calls = json.loads(calls_json)
    rclpy.init()
    node = rclpy.create_node("test_set_parameters")
    try:
        clients = {}
        for target, _, _ in calls:
            if target not in clients:
                clients[target] = node.create_client(SetParameters, f"/{target}/set_parameters")
                if not clients[target].wait_for_service(timeout_sec=20.0):
                    print(json.dumps([target, "", False, "service not available"]), flush=True)
                    return 1
        deadline = time.monotonic() + 60.0
        while not Path(trigger).exists() and time.monotonic() < deadline:
            time.sleep(0.005)
        for target, name, value in calls:
            message: ParameterMsg = Parameter(name, value=value).to_parameter_msg()
            future = clients[target].call_async(SetParameters.Request(parameters=[message]))
            rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
            if future.result() is None:
                print(json.dumps([target, name, False, "no answer"]), flush=True)
                return 1
            (result,) = future.result().results
            print(json.dumps([target, name, result.successful, result.reason]), flush=True)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
