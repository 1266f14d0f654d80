"""The pure core never imports rclpy: only the ``nodes`` subpackages may."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import servo_control
import servo_sim

REPO = Path(__file__).resolve().parents[2]


def core_modules() -> list[str]:
    names = []
    for package in (servo_sim, servo_control):
        for info in pkgutil.iter_modules(package.__path__, f"{package.__name__}."):
            if not info.name.endswith(".nodes"):
                names.append(info.name)
    return names


def test_core_modules_are_found() -> None:
    names = core_modules()
    for required in ("servo_sim.plant", "servo_sim.reference", "servo_sim.simulation"):
        assert required in names
    assert {"servo_sim.metrics", "servo_sim.paper", "servo_control.adaptive"} <= set(names)


def test_importing_the_core_does_not_import_rclpy() -> None:
    imports = "; ".join(f"import {name}" for name in core_modules())
    probe = f"import sys; {imports}; print(sorted(m for m in sys.modules if 'rclpy' in m))"
    done = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_the_core_does_not_depend_on_the_shell() -> None:
    """servo_sim and servo_control (outside nodes/) import nothing of servo_sil."""
    imports = "; ".join(f"import {name}" for name in core_modules())
    probe = (
        f"import sys; {imports}; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'servo_sil'))"
    )
    done = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
