"""YAML read as ROS 2 reads parameter files: YAML 1.2 floats (``1e308``, ``5e3``, ``.5``).

PyYAML implements YAML 1.1, whose floats need a dot: there ``5e3`` and ``1e308`` are strings,
while ROS 2's parameter-file parser (rcl_yaml_param_parser) and the YAML 1.2 core schema read
them as numbers. :func:`load` is the one YAML reader of the project's parameter files (the config
files, ``--params-file``, command-line values): a safe loader that also resolves every YAML 1.2
float. Quoted scalars stay strings, as in ROS.
"""

from __future__ import annotations

import re
from typing import Any

import yaml

#: A float of the YAML 1.2 core schema (exponent without a dot included), or .inf / .nan.
FLOAT_1_2 = re.compile(
    r"""^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
    re.VERBOSE,
)


class RosLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` plus the YAML 1.2 floats (integers still resolve as integers)."""


RosLoader.add_implicit_resolver("tag:yaml.org,2002:float", FLOAT_1_2, list("-+.0123456789"))

#: What :func:`load` raises for text that is not YAML.
YAMLError = yaml.YAMLError


def load(text: str) -> Any:
    """The YAML document of ``text`` as ROS reads parameter files; raises :data:`YAMLError`."""
    return yaml.load(text, Loader=RosLoader)  # RosLoader is a SafeLoader


def one_line(error: BaseException) -> str:
    """A YAML (or decoding) error's text on one line (PyYAML spreads it over several)."""
    return " ".join(str(error).split())
