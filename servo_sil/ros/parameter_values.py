"""Parameter values and services as rcl_interfaces messages: the conversions that
``servo-sil param`` and the live bridge share."""

from __future__ import annotations

from typing import Any

from servo_sil.errors import SilError

#: ``rcl_interfaces/ParameterType`` codes -> the names ``ros2 param`` prints.
TYPE_NAMES = {
    1: "bool", 2: "integer", 3: "double", 4: "string", 5: "byte array",
    6: "bool array", 7: "integer array", 8: "double array", 9: "string array",
}  # fmt: skip
DOUBLE_TYPE = 3


def parameter_value(value: Any) -> Any:
    """An ``rcl_interfaces/ParameterValue`` of a Python value (bool, int, float, str, lists)."""
    from rcl_interfaces.msg import ParameterType, ParameterValue

    if isinstance(value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    if isinstance(value, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    if isinstance(value, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    if isinstance(value, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return ParameterValue(type=ParameterType.PARAMETER_STRING_ARRAY, string_array_value=value)
    if isinstance(value, list) and all(isinstance(v, (int, float)) for v in value):
        return ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[float(v) for v in value]
        )
    raise SilError(f"cannot send {value!r} as a parameter value")


def python_value(value: Any) -> Any:
    """The Python value of an ``rcl_interfaces/ParameterValue``."""
    field = {
        1: "bool_value",
        2: "integer_value",
        3: "double_value",
        4: "string_value",
        5: "byte_array_value",
        6: "bool_array_value",
        7: "integer_array_value",
        8: "double_array_value",
        9: "string_array_value",
    }.get(value.type)
    return None if field is None else getattr(value, field)


def parameter_service(service: str) -> type:
    """The service type of ``/<node>/<service>`` (list, get, set or describe parameters)."""
    from rcl_interfaces import srv

    return {
        "list_parameters": srv.ListParameters,
        "get_parameters": srv.GetParameters,
        "set_parameters": srv.SetParameters,
        "describe_parameters": srv.DescribeParameters,
    }[service]
