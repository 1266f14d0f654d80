"""Test helper: wait for the bag player's parameter service, wait ``delay`` s, set ``paused`` to
false, print the wall time (ns) of the request on stdout."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import rclpy
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

from servo_sil.interfaces import PLAYER_NODE

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ros_node import shut_down


def main(delay: str) -> int:
    rclpy.init()
    node = rclpy.create_node("test_resume_player")
    try:
        client = node.create_client(SetParameters, f"/{PLAYER_NODE}/set_parameters")
        if not client.wait_for_service(timeout_sec=30.0):
            print("service not available", file=sys.stderr)
            return 1
        time.sleep(float(delay))
        request = SetParameters.Request()
        value = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=False)
        request.parameters = [Parameter(name="paused", value=value)]
        sent = time.time_ns()
        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
        result = future.result()
        if result is None or not result.results[0].successful:
            print(f"refused: {result}", file=sys.stderr)
            return 1
        print(sent, flush=True)
        return 0
    finally:
        shut_down(node)


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
