"""The launcher (``servo_sil/graph/``) and the plots (``servo_sil/analysis/plot*.py``,
``placement.py``) stay readable: no function longer than ``LIMIT`` lines (issue 21)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LIMIT = 60
FILES = sorted(
    [
        *(REPO / "servo_sil" / "graph").glob("*.py"),
        *(REPO / "servo_sil" / "analysis").glob("plot*.py"),
        REPO / "servo_sil" / "analysis" / "placement.py",
    ]
)


def long_functions(path: Path, limit: int = LIMIT) -> list[str]:
    """``name (N lines)`` of every function of ``path`` over ``limit`` lines."""
    tree = ast.parse(path.read_text(), str(path))
    return [
        f"{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for node in ast.walk(tree)
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        and node.end_lineno is not None
        and node.end_lineno - node.lineno + 1 > limit
    ]


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_no_function_is_too_long(path: Path) -> None:
    assert long_functions(path) == []


def test_the_check_sees_a_long_function(tmp_path: Path) -> None:
    source = tmp_path / "m.py"
    source.write_text("def f():\n" + "    x = 1\n" * LIMIT)
    assert long_functions(source) == [f"f ({LIMIT + 1} lines)"]
