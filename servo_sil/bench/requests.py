"""Parameter requests to a running graph, and how long each waited for its answer.

``python -m servo_sil.bench.requests --node servo_simulator --count 40`` waits for the node's
parameter services, then sends ``--count`` requests one after another, ``--interval`` s apart,
alternating ``get_parameters`` and a ``set_parameters`` that sets a writable parameter to the
value it has (the node validates and applies it as any change, but the run stays the same), and
prints one JSON line: the answer times in ms, in order, and the failures. It is what ``servo-sil
param get/set`` does per call, without the interpreter start of each call.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any


def ask(
    node_name: str, count: int, interval: float, parameter: str, wait: float, after: str | None
) -> dict[str, Any]:
    """Send the requests (see the module doc), once ``after`` exists if given (a run folder's
    ready file: the simulator is stepping); the answer times, failures and wall times."""
    import rclpy
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init()
    node = rclpy.create_node("bench_requests")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    base = f"/{node_name.lstrip('/')}"
    getter = node.create_client(GetParameters, f"{base}/get_parameters")
    setter = node.create_client(SetParameters, f"{base}/set_parameters")
    if not (
        getter.wait_for_service(timeout_sec=wait) and setter.wait_for_service(timeout_sec=wait)
    ):
        rclpy.try_shutdown()
        return {"error": f"no parameter services of {base} within {wait:g} s"}
    current = _call(executor, getter, GetParameters.Request(names=[parameter]), wait)
    if current is None or not current.values:
        rclpy.try_shutdown()
        return {"error": f"{base} did not answer get_parameters({parameter})"}
    from rcl_interfaces.msg import Parameter as ParameterMsg

    same = SetParameters.Request(parameters=[ParameterMsg(name=parameter, value=current.values[0])])
    deadline = time.monotonic() + wait
    while after is not None and not Path(after).exists() and time.monotonic() < deadline:
        time.sleep(0.005)
    began = time.time()
    times: list[float | None] = []
    refused = 0
    for i in range(count):
        client, request = (
            (getter, GetParameters.Request(names=[parameter])) if i % 2 else (setter, same)
        )
        started = time.perf_counter()
        answer = _call(executor, client, request, wait)
        times.append(None if answer is None else 1e3 * (time.perf_counter() - started))
        if answer is not None and i % 2 == 0 and not all(r.successful for r in answer.results):
            refused += 1
        time.sleep(interval)
    rclpy.try_shutdown()
    return {
        "answer_ms": times,
        "unanswered": times.count(None),
        "refused": refused,
        "first_wall_time": began,
        "last_wall_time": time.time(),
    }


def _call(executor: Any, client: Any, request: Any, timeout: float) -> Any:
    future = client.call_async(request)
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    return future.result() if future.done() else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m servo_sil.bench.requests")
    parser.add_argument("--node", default="servo_simulator")
    parser.add_argument("--parameter", default="command_timeout", help="a writable parameter")
    parser.add_argument("--count", type=int, default=40)
    parser.add_argument("--interval", type=float, default=0.05, help="s between two requests")
    parser.add_argument("--wait", type=float, default=30.0, help="s for the services, each answer")
    parser.add_argument("--after", help="start once this file exists (a run's ready file)")
    args = parser.parse_args(argv)
    from servo_sil.ros.node_support import ensure_localhost_discovery

    ensure_localhost_discovery()
    result = ask(args.node, args.count, args.interval, args.parameter, args.wait, args.after)
    print(json.dumps(result), flush=True)
    return 0 if "error" not in result else 1


if __name__ == "__main__":
    sys.exit(main())
