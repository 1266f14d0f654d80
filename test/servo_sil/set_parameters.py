"""Test helper: set parameters of live nodes through their standard set_parameters services.

``set_parameters.py TRIGGER JSON``: JSON is a list of ``[node, name, value]``; the helper connects
to every service first, waits until the file TRIGGER exists (max 60 s), then makes the calls in
order, as fast as they answer, and prints one JSON line per call: ``[node, name, successful,
reason]``. Tests call :func:`set_while_running` (``import set_parameters``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_node import shut_down
from run_events import progress_at, wait_for_event


def set_while_running(
    processes: dict, run_dir: Path, calls: list[list[Any]], percent: int, answers: list[Any]
) -> threading.Thread:
    """From a launch ``on_started`` hook: start this script against the run's graph at once (so
    its own start-up, seconds on a loaded machine, does not decide when the calls land), and make
    the calls once the simulator reports ``percent`` progress; the answers are appended to
    ``answers`` (join the thread it returns before reading them: the run may end first)."""
    domain = json.loads((run_dir / "settings.json").read_text())["ros_domain_id"]
    env = os.environ | {"ROS_DOMAIN_ID": str(domain)}
    trigger = run_dir / "set-parameters-now"
    client = subprocess.Popen(
        [sys.executable, __file__, str(trigger), json.dumps(calls)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )

    def worker() -> None:
        wait_for_event(run_dir, progress_at(percent), timeout=60)
        trigger.touch()
        try:
            text, _ = client.communicate(timeout=60)
        finally:
            if client.poll() is None:
                client.kill()
                client.wait()
        answers.extend(json.loads(line) for line in text.splitlines() if line.startswith("["))

    thread = threading.Thread(target=worker, daemon=True)
    thread.start()
    return thread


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
        shut_down(node)


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
