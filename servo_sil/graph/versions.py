"""What a run ran on: the package's version and git revision, Python, rclpy, numpy and the RMW.

Recorded with every run (``spec.json``, the bag) and every benchmark. Outside a git checkout (a
wheel, a colcon install) the revision is None and the installed version says what ran.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

#: The source tree of an editable install or a checkout (three levels above this file).
SOURCE_TREE = Path(__file__).resolve().parents[2]
#: The RMW of a run that does not choose one (``RMW_IMPLEMENTATION`` unset).
DEFAULT_RMW = "rmw_fastrtps_cpp"


def distribution_version(*names: str) -> str | None:
    """The installed version of the first of ``names`` that is installed, else None."""
    for name in names:
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return None


def git_revision() -> str | None:
    """The source tree's git revision (with ``-dirty``), or None outside a checkout."""
    if not (SOURCE_TREE / ".git").exists():
        return None
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=SOURCE_TREE,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def run_versions() -> dict[str, Any]:
    """Package version, git revision, Python, rclpy, numpy, RMW and its version."""
    rmw = os.environ.get("RMW_IMPLEMENTATION") or DEFAULT_RMW
    package = rmw.replace("_", "-")
    return {
        "servo_sil": distribution_version("servo_sil", "servo-sil"),
        "git_revision": git_revision(),
        "python": platform.python_version(),
        "rclpy": distribution_version("ros-jazzy-rclpy", "ros-rclpy", "rclpy"),
        "numpy": distribution_version("numpy"),
        "rmw": rmw,
        "rmw_version": distribution_version(f"ros-jazzy-{package}", f"ros-{package}"),
    }
