"""SCHED_FIFO for the graph's processes in real-time runs (when the OS grants it)."""

from __future__ import annotations

import subprocess
import sys

import pytest

PROBE = (
    "from servo_sil.ros.node_support import apply_realtime_priority, scheduling_policy;"
    "print(apply_realtime_priority()); print(scheduling_policy())"
)


def probe(value: str | None) -> list[str]:
    env = {"PATH": "/usr/bin:/bin"}
    if value is not None:
        env["SERVO_SIL_REALTIME_PRIORITY"] = value
    done = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines()


@pytest.mark.parametrize("value", [None, "0", ""])
def test_not_asked_keeps_normal_priority(value: str | None) -> None:
    assert probe(value) == ["None", "normal"]


def test_bad_value_is_said_and_ignored() -> None:
    note, policy = probe("high")
    assert "not an integer" in note and policy == "normal"


def test_granted_or_said_why_not() -> None:
    note, policy = probe("7")
    if note.startswith("SCHED_FIFO priority 7 for"):
        assert policy == "SCHED_FIFO 7"
    else:
        assert "not granted" in note and policy == "normal"
