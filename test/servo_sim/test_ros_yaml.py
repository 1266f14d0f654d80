"""YAML read as ROS reads parameter files: YAML 1.2 floats, integers, quoted strings."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from servo_sim import ros_yaml


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("1e308", 1e308), ("5e3", 5000.0), ("-5E-3", -0.005), ("+2e2", 200.0), (".5", 0.5),
        ("5.", 5.0), ("1.5e+3", 1500.0), ("5", 5), ("-7", -7), ("true", True),
        ('"5e3"', "5e3"), ("'1e308'", "1e308"), ("1e", "1e"), ("e5", "e5"), ("1.2.3", "1.2.3"),
    ],
)  # fmt: skip
def test_yaml_1_2_floats_are_numbers_and_quoted_text_stays_text(text: str, value) -> None:
    loaded = ros_yaml.load(text)
    assert loaded == value and type(loaded) is type(value)


def test_special_floats_and_the_safe_loader_is_unchanged() -> None:
    import yaml

    assert ros_yaml.load(".inf") == math.inf and ros_yaml.load("-.inf") == -math.inf
    assert math.isnan(ros_yaml.load(".nan"))
    assert yaml.safe_load("5e3") == "5e3"  # PyYAML's own loader is left as it was


FORMATS = ("e", "E", "g", ".17g", ".3e", "r")


@given(st.floats(allow_nan=False, allow_infinity=False), st.sampled_from(FORMATS))
def test_any_finite_float_in_any_spelling_reads_as_the_number_it_spells(x: float, fmt: str) -> None:
    text = repr(x) if fmt == "r" else format(x, fmt)
    assert ros_yaml.load(text) == float(text)
    assert ros_yaml.load(f"a: {text}") == {"a": float(text)}


@given(st.integers(-(2**63), 2**63 - 1))
def test_integers_stay_integers(n: int) -> None:
    assert ros_yaml.load(str(n)) == n and isinstance(ros_yaml.load(str(n)), int)


@given(st.text(max_size=60))
def test_any_text_loads_or_raises_a_yaml_error_of_one_line(text: str) -> None:
    try:
        ros_yaml.load(text)
    except ros_yaml.YAMLError as error:
        assert "\n" not in ros_yaml.one_line(error)
