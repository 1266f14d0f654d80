"""Messages as ``ros2 topic echo`` prints them (the output of rosidl_runtime_py's
``message_to_yaml`` / ``message_to_csv``, which is not installable here)."""

from __future__ import annotations

import array
import sys
from dataclasses import dataclass
from typing import Any

import yaml

#: ros2cli truncates arrays, bytes and strings after this many elements unless told otherwise.
DEFAULT_TRUNCATE_LENGTH = 128


def _type_label(value_type: Any) -> str:
    from rosidl_parser.definition import (
        AbstractString,
        AbstractWString,
        BasicType,
        NamedType,
        NamespacedType,
    )

    if isinstance(value_type, BasicType):
        return value_type.typename
    if isinstance(value_type, AbstractString):
        return "string"
    if isinstance(value_type, AbstractWString):
        return "wstring"
    if isinstance(value_type, NamedType):
        return value_type.name
    if isinstance(value_type, NamespacedType):
        return "/".join(value_type.namespaced_name())
    return "unknown"


def _array_summary(value: Any, slot_type: Any) -> str:
    """``<sequence type: double, length: 3>`` as ros2's ``--no-arr`` prints it."""
    from rosidl_parser.definition import Array, BoundedSequence, UnboundedSequence

    label = _type_label(slot_type.value_type)
    if isinstance(slot_type, Array):
        return f"<array type: {label}[{slot_type.size}]>"
    if isinstance(slot_type, BoundedSequence):
        return f"<sequence type: {label}[{slot_type.maximum_size}], length: {len(value)}>"
    if isinstance(slot_type, UnboundedSequence):
        return f"<sequence type: {label}, length: {len(value)}>"
    return "unknown"


def _is_sequence(value: Any) -> bool:
    import numpy

    return isinstance(value, (list, tuple, array.array, numpy.ndarray))


def _is_message(value: Any) -> bool:
    return hasattr(value, "get_fields_and_field_types") and hasattr(value, "SLOT_TYPES")


@dataclass(frozen=True)
class FormatOptions:
    """What to leave out or shorten when printing a message."""

    truncate_length: int | None = DEFAULT_TRUNCATE_LENGTH
    no_arr: bool = False
    no_str: bool = False


def to_plain(value: Any, options: FormatOptions = FormatOptions(), slot_type: Any = None) -> Any:
    """A message or field value as plain dicts, lists and scalars, fields in ``.msg`` order."""
    import numpy

    limit = options.truncate_length
    if _is_message(value):
        fields = value.get_fields_and_field_types()
        return {
            name: to_plain(getattr(value, name), options, slot)
            for name, slot in zip(fields, value.SLOT_TYPES, strict=True)
        }
    if isinstance(value, bytes):
        text = "".join(chr(c) for c in value[: limit if limit is not None else len(value)])
        return text + "..." if limit is not None and len(value) > limit else text
    if isinstance(value, str):
        if options.no_str:
            return f"<string length: <{len(value)}>>"
        return value[:limit] + "..." if limit is not None and len(value) > limit else value
    if _is_sequence(value):
        if options.no_arr and slot_type is not None:
            return _array_summary(value, slot_type)
        kind = tuple if isinstance(value, tuple) else list
        items = [to_plain(v, options) for v in value[: limit if limit is not None else len(value)]]
        if limit is not None and len(value) > limit:
            items.append("...")
        return kind(items)
    if isinstance(value, numpy.generic):
        return value.item()
    return value


def message_to_yaml(msg: Any, options: FormatOptions = FormatOptions(), flow: bool = False) -> str:
    """A message as ``ros2 topic echo`` prints it (block-style YAML, fields in order)."""
    return yaml.dump(
        to_plain(msg, options),
        sort_keys=False,
        allow_unicode=True,
        width=sys.maxsize,
        default_flow_style=flow,
    )


def message_to_csv(msg: Any, options: FormatOptions = FormatOptions()) -> str:
    """Every leaf field of a message, depth first, comma separated (``ros2 topic echo --csv``)."""
    limit = options.truncate_length

    def cell(value: Any, slot_type: Any = None) -> str:
        if _is_message(value):
            return message_to_csv(value, options)
        if _is_sequence(value):
            if options.no_arr and slot_type is not None:
                return _array_summary(value, slot_type)
            cells = []
            for i, item in enumerate(value):
                if limit is not None and i >= limit:
                    cells.append("...")
                    break
                cells.append(cell(item))
            return ",".join(cells)
        if isinstance(value, str) and options.no_str:
            return f"<string length: <{len(value)}>>"
        if isinstance(value, bytes) and limit is not None and len(value) > limit:
            value = value[:limit] + b"..."
        elif isinstance(value, str) and limit is not None and len(value) > limit:
            value = value[:limit] + "..."
        return str(value)

    fields = msg.get_fields_and_field_types()
    return ",".join(cell(getattr(msg, n), s) for n, s in zip(fields, msg.SLOT_TYPES, strict=True))


def value_to_text(
    value: Any, options: FormatOptions = FormatOptions(), csv: bool = False, flow: bool = False
) -> str:
    """One echoed item (a message or a selected field) as text, without the ``---`` separator."""
    if _is_message(value):
        return message_to_csv(value, options) if csv else message_to_yaml(value, options, flow)
    plain = to_plain(value, options)
    if csv:
        return ",".join(map(str, plain)) if isinstance(plain, (list, tuple)) else str(plain)
    if isinstance(plain, (list, tuple, dict)):
        return yaml.dump(plain, sort_keys=False, allow_unicode=True, width=sys.maxsize)
    return f"{plain}\n"
