"""``servo-sil live`` on its own: serves whatever runs on the domain (here the topic test
publisher), stops cleanly on Ctrl-C, and says why when it cannot serve."""

from __future__ import annotations

import itertools
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from servo_sil.bag.schemas import typestore
from servo_sil.live.client import LiveClient

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(120)]

PUBLISHER = Path(__file__).resolve().parents[1] / "topic_publisher.py"


def serve(processes, *args: str):
    """Start `servo-sil live` and return (process, port) once it listens."""
    proc = processes.start("live", [sys.executable, "-m", "servo_sil", "live", *args])
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        found = re.search(r"live view on ws://127\.0\.0\.1:(\d+)", proc.log_tail(20))
        if found:
            return proc, int(found.group(1))
        assert proc.alive(), proc.log_tail()
        time.sleep(0.05)
    raise AssertionError(proc.log_tail())


def test_serves_any_graph_of_the_domain_and_stops_on_ctrl_c(processes, tmp_path: Path) -> None:
    processes.start(
        "publisher", [sys.executable, str(PUBLISHER), "--rate", "50", "--duration", "60"]
    )
    live, port = serve(processes, "--port", "0", "--max-rate", "0")
    with LiveClient(f"ws://127.0.0.1:{port}") as client:
        wanted = {"/joint_states", "/servo/reference"}
        assert client.wait_for(lambda: wanted <= set(client.topics()), 30)
        assert client.topics()["/servo/reference"]["schemaName"] == (
            "trajectory_msgs/msg/JointTrajectory"
        )
        client.subscribe(["/joint_states"])
        assert client.wait_for(lambda: len(client.messages) >= 20, 30)
        states = [
            typestore().deserialize_cdr(m.data, "sensor_msgs/msg/JointState")
            for m in client.messages
        ]
        assert {s.header.frame_id for s in states} == {"test_frame"}
        assert {s.position[0] for s in states} == {0.25}
        stamps = [s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec for s in states]
        assert [m.log_time_ns for m in client.messages[: len(stamps)]] == stamps
        # --max-rate 0: every message (stamps 1 ms apart in this publisher).
        assert {b - a for a, b in itertools.pairwise(stamps)} == {1_000_000}
    # live probe: the same from the command line, as a table and a plot.
    png = tmp_path / "probe.png"
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "servo_sil",
            "live",
            "probe",
            "--url",
            f"ws://127.0.0.1:{port}",
            "--topics",
            "/joint_states",
            "--duration",
            "1",
            "--plot",
            str(png),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    row = next(line for line in out.stdout.splitlines() if line.startswith("| /joint_states"))
    assert int(row.split("|")[3]) >= 20
    assert png.stat().st_size > 10_000
    live.popen.send_signal(signal.SIGINT)
    assert live.popen.wait(timeout=20) == 0, live.log_tail()


def refusal(*argv: str) -> str:
    """The one-line error of ``servo-sil live ARGV``, which must exit 2 without a traceback."""
    out = subprocess.run(
        [sys.executable, "-m", "servo_sil", "live", *argv],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    return out.stderr


def test_no_server_is_a_clear_error_for_probe() -> None:
    with socket.socket() as free:
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    error = refusal("probe", "--url", f"ws://127.0.0.1:{port}")
    assert f"cannot connect to ws://127.0.0.1:{port}" in error


def test_a_busy_port_is_a_clear_error() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        error = refusal("--port", str(port))
    assert f"cannot serve on 127.0.0.1:{port}" in error
