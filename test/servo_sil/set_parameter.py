"""Test helper: set a string parameter of a node, once per value given, through the standard
set_parameters service; prints one result line per value."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import rclpy
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters


def main(trigger: str, node_name: str, name: str, *values: str) -> int:
    """Connect to the service, wait until the file ``trigger`` exists (max 60 s), then set."""
    rclpy.init()
    node = rclpy.create_node("test_set_parameter")
    try:
        client = node.create_client(SetParameters, f"/{node_name}/set_parameters")
        if not client.wait_for_service(timeout_sec=10.0):
            print("service not available")
            return 1
        deadline = time.monotonic() + 60.0
        while not Path(trigger).exists() and time.monotonic() < deadline:
            time.sleep(0.005)
        for value in values:
            request = SetParameters.Request()
            request.parameters = [
                Parameter(
                    name=name,
                    value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value),
                )
            ]
            future = client.call_async(request)
            rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
            if future.result() is None:
                print("no answer")
                return 1
            for result in future.result().results:
                print(f"{value}: successful={result.successful} reason={result.reason}", flush=True)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
