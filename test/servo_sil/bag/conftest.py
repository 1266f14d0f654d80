"""Bag tests: this folder on sys.path (``import bag_fixtures``) and the shared fixtures."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bag_fixtures


@pytest.fixture
def small_bag(tmp_path: Path) -> tuple[Path, dict[str, list[tuple[int, bytes]]]]:
    """A finished 0.5 s bag with /clock, /joint_states and /servo/reference at 1 kHz."""
    path = tmp_path / "small"
    settings = {"clock_mode": "lockstep", "gains": [1, 2], "note": 'it\'s "quoted"'}
    return path, bag_fixtures.write_small_bag(path, settings=settings)
