"""Message types and ``--field`` paths of ``servo-sil topic``: a type string to its class, a
path such as ``points[0].positions`` to steps, checked against the type and applied to a message."""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from servo_sil.errors import SilError


def message_class(type_name: str) -> type:
    """The Python class of a message type string such as ``sensor_msgs/msg/JointState``."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise SilError(
            f"'{type_name}' is not a message type (expected e.g. sensor_msgs/msg/JointState)"
        )
    package, kind, name = parts
    try:
        module = importlib.import_module(f"{package}.{kind}")
    except ModuleNotFoundError:
        wheel = "ros-jazzy-" + package.replace("_", "-")
        raise SilError(
            f"message type {type_name} is not installed here; install its Python package"
            f" (pip install {wheel})"
        ) from None
    try:
        cls = getattr(module, name)
    except AttributeError:
        raise SilError(f"package {package} has no message {name} ({type_name})") from None
    if not hasattr(cls, "get_fields_and_field_types"):
        raise SilError(f"{type_name} is not a ROS message type")
    return cls


def type_name_of(cls: type) -> str:
    """``pkg/msg/Name`` of a message class."""
    package = cls.__module__.split(".")[0]
    return f"{package}/msg/{cls.__name__}"


@dataclass(frozen=True)
class FieldStep:
    """One step of a ``--field`` path: a field name and an optional index into it."""

    name: str
    index: int | None = None

    def __str__(self) -> str:
        return self.name if self.index is None else f"{self.name}[{self.index}]"


def parse_field_path(text: str) -> list[FieldStep]:
    """``points[0].positions`` -> steps; ``a.b`` selects sub-fields, ``[i]`` an element."""
    steps: list[FieldStep] = []
    for part in filter(None, text.split(".")):
        name, bracket, rest = part.partition("[")
        index = None
        if bracket:
            if not rest.endswith("]") or not rest[:-1].lstrip("-").isdigit():
                raise SilError(f"invalid --field '{text}': '{part}' should be name or name[index]")
            index = int(rest[:-1])
        if not name.isidentifier():
            raise SilError(f"invalid --field '{text}': '{name}' is not a field name")
        steps.append(FieldStep(name, index))
    if not steps:
        raise SilError(f"invalid --field '{text}'")
    return steps


def check_field_path(cls: type, steps: Sequence[FieldStep]) -> None:
    """Raise a :class:`SilError` naming the valid fields when ``steps`` do not exist in ``cls``."""
    from rosidl_parser.definition import AbstractNestedType, NamespacedType

    current: Any = cls
    done: list[str] = []
    for step in steps:
        if current is None:
            raise SilError(f"--field {'.'.join(done)} is not a message; it has no field {step}")
        fields = list(current.get_fields_and_field_types())
        if step.name not in fields:
            raise SilError(
                f"--field: {type_name_of(current)} has no field '{step.name}';"
                f" its fields: {', '.join(fields)}"
            )
        slot_type = current.SLOT_TYPES[fields.index(step.name)]
        if step.index is not None:
            if not isinstance(slot_type, AbstractNestedType):
                raise SilError(
                    f"--field: {step.name} is not an array, it cannot take [{step.index}]"
                )
            slot_type = slot_type.value_type
        if isinstance(slot_type, NamespacedType):
            current = message_class("/".join(slot_type.namespaced_name()))
        else:
            current = None
        done.append(str(step))


def select_field(msg: Any, steps: Sequence[FieldStep]) -> Any:
    """The value at ``steps`` inside ``msg`` (checked against the type beforehand)."""
    value = msg
    for step in steps:
        value = getattr(value, step.name)
        if step.index is not None:
            try:
                value = value[step.index]
            except IndexError:
                raise SilError(
                    f"--field {step}: index out of range, this message has {len(value)} elements"
                ) from None
    return value
