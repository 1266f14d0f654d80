"""The machine a benchmark ran on: cores, CPU, OS, versions, git revision, load average."""

from __future__ import annotations

import os
import platform
from datetime import datetime
from pathlib import Path
from typing import Any


def cpu_model() -> str:
    """The CPU model name of /proc/cpuinfo (else ``platform.processor()``)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def machine_info() -> dict[str, Any]:
    """Cores, CPU, OS, Python, rclpy, numpy, RMW, git revision, load average, date."""
    from servo_sil.graph.versions import run_versions

    versions = run_versions()
    return {
        "cores": os.cpu_count(),
        "cpu": cpu_model(),
        "os": platform.platform(),
        "python": versions["python"],
        "rclpy": versions["rclpy"],
        "numpy": versions["numpy"],
        "rmw": versions["rmw"],
        "git_revision": versions["git_revision"],
        "load_average_at_start": load_average(),
        "date": datetime.now().isoformat(timespec="seconds"),
    }
